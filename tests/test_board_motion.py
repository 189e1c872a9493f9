"""``synth.motion.BoardMotion.T_at``, vectorised (issue 14: it looped in Python over every mocap sample, about
30 s of CPU for a 620 s take at 120 Hz): the same poses, bit for bit, as the per-sample loop it replaced."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from multilog_bpy.synth.motion import BoardMotion
from multilog_bpy.transforms import make_T


def _per_sample(m: BoardMotion, t: np.ndarray) -> np.ndarray:
    """The loop that T_at was: each instant on its own (hold: the hold's pose; move: smoothstep Slerp)."""
    starts, ends = m.capture_t_s - m.hold_s / 2, m.capture_t_s + m.hold_s / 2
    rots = Rotation.from_matrix(m.T_mocap_marker[:, :3, :3])
    out = np.empty((t.size, 4, 4))
    for n, tn in enumerate(t):
        k = int(np.searchsorted(starts, tn, side="right")) - 1
        if k < 0:
            out[n] = m.T_mocap_marker[0]
        elif tn <= ends[k] or k == len(starts) - 1:
            out[n] = m.T_mocap_marker[k]
        else:
            u = np.clip((tn - ends[k]) / (starts[k + 1] - ends[k]), 0.0, 1.0)
            u = u * u * (3 - 2 * u)
            R = Slerp([0.0, 1.0], rots[[k, k + 1]])([u]).as_matrix()[0]
            out[n] = make_T(R, (1 - u) * m.T_mocap_marker[k, :3, 3] + u * m.T_mocap_marker[k + 1, :3, 3])
    return out


def test_vectorised_T_at_equals_the_per_sample_loop():
    rng = np.random.default_rng(4)
    K = 6
    T = make_T(Rotation.random(K, random_state=5).as_matrix(), rng.uniform(-3000, 3000, (K, 3)))
    cap = 2.0 + np.arange(K) * 4.0
    starts, ends = cap - 0.5, cap + 0.5
    t = np.concatenate([rng.uniform(-2.0, 30.0, 400), starts, ends, [cap[-1] + 5.0, -1.0]])  # edges included
    for wobble in (0.0, 8.0):
        m = BoardMotion(capture_t_s=cap, T_mocap_marker=T, hold_s=1.0, move_s=3.0, wobble_deg=wobble, wobble_seed=2)
        got, in_vol = m.T_at(t)
        want = _per_sample(m, t)
        if wobble:
            want[:, :3, :3] = want[:, :3, :3] @ m._wobble(t)
        assert np.array_equal(got, want)
        assert np.array_equal(in_vol, t <= m.end_s)
    # a hold's pose during the hold, and half-way between two holds the smoothstep's midpoint
    m = BoardMotion(capture_t_s=cap, T_mocap_marker=T, hold_s=1.0, move_s=3.0)
    assert np.array_equal(m.T_at(np.array([cap[2] + 0.3]))[0][0], T[2])
    mid = m.T_at(np.array([(ends[2] + starts[3]) / 2]))[0][0]
    np.testing.assert_allclose(mid[:3, 3], (T[2, :3, 3] + T[3, :3, 3]) / 2, atol=1e-9)
