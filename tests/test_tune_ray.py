"""``multilog tune --engine ray``: one Ray task per camera on a local Ray (loopback only, one CPU); the
tuned calibration and the report are byte-identical to the local engine's."""

from __future__ import annotations

import json
import os

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"   # every Ray address on loopback
import pytest  # noqa: E402
import ray  # noqa: E402
from test_tuning_session import session_dir  # noqa: E402,F401  (the fixture)

from multilog_bpy.cli import main  # noqa: E402

pytestmark = pytest.mark.slow   # a local Ray starts


def test_tune_on_ray_equals_local(session_dir, tmp_path, capsys):  # noqa: F811
    root, _ = session_dir
    common = ["tune", str(root), "--calibration", str(root / "calibration.json"), "--method", "grid",
              "--grid-rotation-deg", "0", "--grid-translation-mm", "20", "--grid-rounds", "1", "--threshold", "0.5"]
    assert main(common + ["--out", str(tmp_path / "local.json"), "--report", str(tmp_path / "local_r.json")]) == 0
    # address="local": always a new cluster of its own, never one that another process on this host started
    ray.init(address="local", num_cpus=1, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    try:
        assert main(common + ["--out", str(tmp_path / "ray.json"), "--report", str(tmp_path / "ray_r.json"),
                              "--engine", "ray"]) == 0
    finally:
        ray.shutdown()
    capsys.readouterr()
    assert (tmp_path / "ray.json").read_bytes() == (tmp_path / "local.json").read_bytes()
    local_r, ray_r = (json.loads((tmp_path / f).read_text()) for f in ("local_r.json", "ray_r.json"))
    for r in (local_r, ray_r):
        for c in r["cameras"]:
            c.pop("seconds")
    assert ray_r == local_r and local_r["cameras"][0]["n_fit"] > 0
