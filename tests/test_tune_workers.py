"""tune's worker processes (``tuning.tune.process_map_cameras``) start fresh, never by fork: a forked child of a
process that had decoded a video waited forever for PyAV's swscale slice threads (the raw-export demo's tune)."""

import threading

import numpy as np

from multilog_bpy.tuning.tune import process_map_cameras
from multilog_bpy.videoio import read_video_frame, write_video


def _first_frame_sum(path, index):
    return int(read_video_frame(path, index).astype(np.int64).sum())


def test_workers_decode_video_after_the_parent_did(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (240, 320, 3), dtype=np.uint8) for _ in range(4)]
    path = write_video(tmp_path / "v.mp4", frames, [0.0, 0.2, 0.4, 0.6])
    here = [_first_frame_sum(path, i) for i in range(3)]        # this process decodes (and scales) first
    out: list = []
    t = threading.Thread(target=lambda: out.extend(process_map_cameras(2)(_first_frame_sum,
                                                                         [(path, i) for i in range(3)])),
                         daemon=True)
    t.start()
    t.join(120)
    assert not t.is_alive(), "a worker hung decoding the video"
    assert out == here
