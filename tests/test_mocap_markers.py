"""Issue 16: marker exports and rigid bodies fitted from named markers (Kabsch), on synthetic truth and on
real exports (../shared/data)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from multilog_bpy.errors import InputError
from multilog_bpy.mocap.markers import MarkerTable, fit_marker_body, kabsch, read_markers

BOITE = ("boite:gauche_ext", "boite:gauche_int", "boite:droite_int", "boite:droite_ext", "boite:avant_gauche",
         "boite:avant_droit", "boite:arriere_droit", "boite:arriere_gauche")


def _synthetic(noise_mm: float, n: int = 60, seed: int = 0):
    """A 5-marker body on a known trajectory; frame 0 is the identity so the fitted frame is the truth's."""
    rng = np.random.default_rng(seed)
    layout = rng.uniform(-150, 150, (5, 3))
    layout -= layout.mean(axis=0)
    R = Rotation.from_rotvec(np.vstack([np.zeros(3), rng.normal(0, 0.6, (n - 1, 3))])).as_matrix()
    t = np.vstack([np.zeros(3), rng.uniform(-1000, 1000, (n - 1, 3))])
    xyz = np.einsum("nij,kj->nki", R, layout) + t[:, None] + rng.normal(0, noise_mm, (n, 5, 3))
    return layout, R, t, xyz


def test_kabsch_recovers_a_known_transform():
    rng = np.random.default_rng(3)
    P = rng.normal(0, 100, (6, 3))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    T[:3, 3] = [10, -20, 30]
    np.testing.assert_allclose(kabsch(P, P @ T[:3, :3].T + T[:3, 3]), T, atol=1e-9)


def test_fit_recovers_the_truth_with_dropouts():
    layout, R, t, xyz = _synthetic(0.0)
    xyz[5, [0, 1]] = np.nan  # 3 seen: fitted
    xyz[6, [0, 1, 2]] = np.nan  # 2 seen: invalid
    xyz[7, :, :] = np.nan
    table = MarkerTable(np.arange(len(xyz)) / 100.0, tuple("abcde"), xyz, 100.0, "mem")
    fit = fit_marker_body(table, "obj", list("abcde"))
    valid = fit.trajectory.valid
    assert not valid[6] and not valid[7] and valid.sum() == len(xyz) - 2
    np.testing.assert_array_equal(fit.n_seen[[5, 6, 7]], [3, 2, 0])
    T = fit.trajectory.T_mocap_marker
    np.testing.assert_allclose(T[valid][:, :3, :3], R[valid], atol=1e-9)
    np.testing.assert_allclose(T[valid][:, :3, 3], t[valid], atol=1e-6)
    np.testing.assert_allclose(fit.layout_mm, layout, atol=1e-9)
    assert np.nanmax(fit.rms_mm) < 1e-9


def test_residual_measures_marker_noise():
    _, _, _, xyz = _synthetic(0.5, n=400)
    table = MarkerTable(np.arange(len(xyz)) / 100.0, tuple("abcde"), xyz, 100.0, "mem")
    fit = fit_marker_body(table, "obj", list("abcde"))
    # 5 markers x 3 coordinates, 6 pose parameters fitted: E[rms^2] = sigma^2 (15 - 6) / 5.
    expected = 0.5 * np.sqrt(9 / 5)
    assert abs(float(np.sqrt(np.mean(fit.rms_mm ** 2))) - expected) < 0.05 * expected


def test_collinear_markers_and_bad_sets_are_refused():
    xyz = np.zeros((2, 3, 3))
    xyz[:, :, 0] = [0, 100, 200]  # on a line
    table = MarkerTable(np.array([0.0, 0.01]), ("a", "b", "c"), xyz, 100.0, "f.csv")
    assert fit_marker_body(table, "line", ["a", "b", "c"]).trajectory.n_valid == 0
    with pytest.raises(InputError, match="f.csv.*needs >= 3 distinct markers"):
        fit_marker_body(table, "x", ["a", "b"])
    with pytest.raises(InputError, match="marker\\(s\\) z not in the export"):
        fit_marker_body(table, "x", ["a", "b", "z"])
    xyz[0, 0] = np.nan
    xyz[1, 1] = np.nan
    with pytest.raises(InputError, match="no frame sees all 3 markers"):
        fit_marker_body(table, "x", ["a", "b", "c"])


def test_vicon_nexus_box_fitted_from_its_eight_markers(shared_data):
    table = read_markers(shared_data / "vicon-nexus-trajectories" / "markers.csv")
    assert len(table.names) == 51 and table.xyz_mm.shape == (580, 51, 3) and table.rate_hz == 100.0
    np.testing.assert_allclose(table.t_mocap_s[[0, -1]], [0.0, 5.79])
    fit = fit_marker_body(table, "boite", BOITE)
    assert fit.trajectory.n_valid == 580 == int((fit.n_seen >= 3).sum())
    # The box is rigid: sub-millimetre residuals (measured: median 0.16 mm, max 1.5 mm).
    assert np.nanmedian(fit.rms_mm) < 0.5 and np.nanmax(fit.rms_mm) < 3.0
    # Independent check: the fitted layout keeps every pairwise marker distance of a fully seen frame.
    X = table.xyz_mm[:, [table.names.index(m) for m in BOITE]]
    i = int(np.flatnonzero(np.isfinite(X).all(axis=(1, 2)))[-1])
    d_raw = np.linalg.norm(X[i][:, None] - X[i][None], axis=2)
    d_fit = np.linalg.norm(fit.layout_mm[:, None] - fit.layout_mm[None], axis=2)
    assert np.abs(d_raw - d_fit).max() < 5.0
    # The person's markers are not rigid: the same fit's residual is far larger.
    person = [n for n in table.names if n.startswith("Daphnee:")][:8]
    assert np.nanmedian(fit_marker_body(table, "Daphnee", person).rms_mm) > 10 * np.nanmedian(fit.rms_mm)


def test_motive_markers_only_exports(shared_data):
    d = shared_data / "motive-1.23-markers-only"
    table = read_markers(d / "test_markers_enabled.csv")
    assert len(table.names) == 18 and table.xyz_mm.shape == (1353, 18, 3) and table.rate_hz == 360.0
    assert 0.5 < table.seen().mean() < 1.0  # drop-outs are NaN, not zeros
    assert not (table.xyz_mm == 0).all(axis=2).any()
    empty = read_markers(d / "test_default.csv")
    assert empty.names == () and empty.t_mocap_s.size == 1353


def _session(tmp_path, mocap_file, extra: str = "") -> object:
    from multilog_bpy.session import load_session

    (tmp_path / "session.toml").write_text(f"""
name = "s"
cameras = []
[mocap]
files = ["{mocap_file}"]
{extra}
[board]
body = "board"
cols = 9
rows = 6
square_mm = 30
""")
    return load_session(tmp_path)


def test_session_marker_body_from_the_vicon_box(tmp_path, shared_data):
    from multilog_bpy.mocap import load_session_trajectories

    markers = ", ".join(f'"{m}"' for m in BOITE)
    s = _session(tmp_path, shared_data / "vicon-nexus-trajectories" / "markers.csv",
                 f"marker_bodies = {{ boite = [{markers}] }}")
    trajs = load_session_trajectories(s)
    assert list(trajs) == ["boite"] and trajs["boite"].n_valid == 580
    ps = trajs["boite"].sample([0.005])  # between two frames: interpolated like any rigid body
    assert ps.valid[0]


@pytest.mark.parametrize("name", ["test_markers_enabled.csv", "test_default.csv"])
def test_session_on_a_markers_only_motive_export_is_one_clear_error(tmp_path, shared_data, name):
    from multilog_bpy.mocap import load_session_trajectories

    s = _session(tmp_path, shared_data / "motive-1.23-markers-only" / name)
    with pytest.raises(InputError, match=f"{name}: no rigid body in the mocap export"):
        load_session_trajectories(s)
    bad = _session(tmp_path, shared_data / "motive-1.23-markers-only" / name,
                   'marker_bodies = { b = ["Unlabeled 1036", "Unlabeled 1037", "nope"] }')
    with pytest.raises(InputError, match="marker body 'b': marker\\(s\\) .*nope.* in no mocap file"):
        load_session_trajectories(bad)


def test_session_marker_bodies_shape_is_checked(tmp_path, shared_data):
    from multilog_bpy.errors import MultilogError

    with pytest.raises(MultilogError, match="mocap.marker_bodies.b: expected a list of >= 3 marker names"):
        _session(tmp_path, shared_data / "vicon-nexus-trajectories" / "markers.csv",
                 'marker_bodies = { b = ["x", "y"] }')


def test_mocap_info_says_what_a_markers_only_export_holds(shared_data, capsys):
    from multilog_bpy.cli import main

    assert main(["mocap", "info", str(shared_data / "motive-1.23-markers-only" / "test_markers_enabled.csv")]) == 0
    out = capsys.readouterr().out
    assert "0 bodies (no rigid body in the file)" in out and "18 markers, 1353 frames at 360.000 Hz" in out
