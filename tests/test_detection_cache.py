"""The board detection cache (calib/detection_cache.py): a second run reads every detection from the cache
and calls no detector, a changed image is detected again, and an entry that is damaged, edited or made for
another key is never trusted: the image is detected again and the entry rewritten."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from multilog_bpy.calib import board, detection_cache
from multilog_bpy.calib.detection_cache import DetectionCache
from multilog_bpy.calib.intrinsics import detect_in_images, list_images
from multilog_bpy.cli import main


@pytest.fixture
def images(shared_data, tmp_path):
    """4 of OpenCV's left*.jpg (9 x 6 boards) and one image with no board, in a folder of their own."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    for p in sorted((shared_data / "opencv-left").glob("left0[1-4].jpg")):
        shutil.copy(p, folder / p.name)
    cv2.imwrite(str(folder / "left99.png"), np.full((480, 640), 128, np.uint8))
    return list_images(folder)


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_a_second_run_reads_the_cache_and_calls_no_detector(images, board_detector_calls, tmp_path):
    first = detect_in_images(images, 9, 6, progress=False, cache=DetectionCache(tmp_path / "cache"))
    # 5 images searched, one (the blank image) without a board
    assert board_detector_calls["calls"] == 5 and len(first[0]) == 4 and len(first[1]) == 1
    again = DetectionCache(tmp_path / "cache")          # a new process's cache: nothing in memory
    second = detect_in_images(images, 9, 6, progress=False, cache=again)
    assert board_detector_calls["calls"] == 5, "the second run called the detector"
    assert again.stats == {"hits": 5, "detected": 0, "untrusted": 0}
    assert _same(first[0], second[0]) and first[1] == second[1] and first[2] == second[2] == (640, 480)
    # and the cached corners are bit for bit what the detector gives
    c = board.detect_corners(board.read_gray(images[0]), 9, 6)
    assert np.array_equal(second[0][str(images[0])], c)


def test_a_changed_image_is_detected_again(images, board_detector_calls, tmp_path):
    detect_in_images(images, 9, 6, progress=False, cache=DetectionCache(tmp_path / "cache"))
    before = board.detect_corners(board.read_gray(images[0]), 9, 6)
    cv2.imwrite(str(images[0]), cv2.flip(cv2.imread(str(images[0])), 1))   # left01.jpg mirrored
    board_detector_calls["calls"] = 0
    cache = DetectionCache(tmp_path / "cache")
    found, _, _ = detect_in_images(images, 9, 6, progress=False, cache=cache)
    assert board_detector_calls["calls"] == 1 and cache.stats == {"hits": 4, "detected": 1, "untrusted": 0}
    now = board.detect_corners(board.read_gray(images[0]), 9, 6)
    assert np.array_equal(found[str(images[0])], now) and not np.allclose(now, before)
    # a copy of an image already seen (another session, another name) is the same entry: no detection
    shutil.copy(images[1], images[1].with_name("copy.jpg"))
    board_detector_calls["calls"] = 0
    detect_in_images([images[1].with_name("copy.jpg")], 9, 6, progress=False, cache=DetectionCache(tmp_path / "cache"))
    assert board_detector_calls["calls"] == 0


def test_other_keys_are_other_entries(images, board_detector_calls, tmp_path):
    """The pattern and the detector are part of the key: asking for another one detects again."""
    detect_in_images(images[:1], 9, 6, progress=False, cache=DetectionCache(tmp_path / "cache"))
    detect_in_images(images[:1], 9, 6, detector="classic", progress=False, cache=DetectionCache(tmp_path / "cache"))
    detect_in_images(images[:1], 8, 6, progress=False, cache=DetectionCache(tmp_path / "cache"))
    assert board_detector_calls["calls"] == 3 and len(list((tmp_path / "cache").rglob("*.json"))) == 3


def _entry(cache: DetectionCache, path, cols=9, rows=6):
    fields = {"sha256": detection_cache.file_sha256(path), "cols": cols, "rows": rows, "detector": "auto",
              "bayer": "", "settings": detection_cache.detector_fingerprint()}
    return cache.entry_path(fields)


@pytest.mark.parametrize("damage", ["truncated", "edited corner", "wrong shape", "other image's entry", "not json"])
def test_a_damaged_entry_is_not_trusted(images, board_detector_calls, tmp_path, damage):
    cache_dir = tmp_path / "cache"
    detect_in_images(images, 9, 6, progress=False, cache=DetectionCache(cache_dir))
    e = _entry(DetectionCache(cache_dir), images[0])
    d = json.loads(e.read_text())
    if damage == "truncated":
        e.write_text(e.read_text()[:100])
    elif damage == "edited corner":          # still parses, plausible numbers: the checksum tells
        d["corners"][7][0] += 3.0
        e.write_text(json.dumps(d))
    elif damage == "wrong shape":
        d["corners"] = d["corners"][:-1]
        d["check"] = detection_cache._check(d["size"], d["corners"])
        e.write_text(json.dumps(d))
    elif damage == "other image's entry":    # an entry copied over another one: its key says so
        shutil.copy(_entry(DetectionCache(cache_dir), images[1]), e)
    else:
        e.write_bytes(b"\x00\xff garbage")
    cache = DetectionCache(cache_dir)
    found, _, _ = detect_in_images(images, 9, 6, progress=False, cache=cache)
    assert cache.stats == {"hits": 4, "detected": 1, "untrusted": 1}
    assert np.array_equal(found[str(images[0])], board.detect_corners(board.read_gray(images[0]), 9, 6))
    again = DetectionCache(cache_dir)                    # rewritten: trusted again
    detect_in_images(images, 9, 6, progress=False, cache=again)
    assert again.stats == {"hits": 5, "detected": 0, "untrusted": 0}


def test_a_folder_that_cannot_be_written_is_only_read(images, tmp_path, caplog):
    blocker = tmp_path / "cache"
    blocker.write_text("a file where the cache folder would be")
    cache = DetectionCache(blocker)
    found, _, _ = detect_in_images(images, 9, 6, progress=False, cache=cache)
    assert len(found) == 4 and cache.stats["detected"] == 5
    assert sum("cannot be written" in r.message for r in caplog.records) == 1


def test_cli_no_cache_and_cache_dir(images, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(detection_cache.ENV, str(tmp_path / "env_cache"))
    assert detection_cache.default_folder() == tmp_path / "env_cache"
    folder = str(images[0].parent)
    assert main(["intrinsics", folder, "--pattern", "9x6", "--no-cache"]) == 0
    assert not (tmp_path / "env_cache").exists()
    assert main(["intrinsics", folder, "--pattern", "9x6", "--cache-dir", str(tmp_path / "mine")]) == 0
    assert len(list((tmp_path / "mine").rglob("*.json"))) == 5 and not (tmp_path / "env_cache").exists()
    capsys.readouterr()
    assert main(["intrinsics", folder, "--pattern", "9x6", "--cache-dir", str(tmp_path / "mine"), "--json"]) == 0
    cached = json.loads(capsys.readouterr().out)
    assert main(["intrinsics", folder, "--pattern", "9x6", "--no-cache", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == cached
