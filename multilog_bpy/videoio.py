"""Camera recordings as video files (mp4, mkv, avi; H.264, H.265, MJPEG), read frame by frame with their
presentation times, never extracted to disk first.

The decoder is PyAV (FFmpeg's libraries, bundled in its wheels). OpenCV's FFmpeg backend
(``opencv-python-headless<4.12``) decodes H.264/H.265 too, but its wheel has no H.264/H.265 *encoder* (the
tests make their videos with the decoder library's own encoder), and ``CAP_PROP_POS_MSEC`` is a frame
index times a nominal rate, not the stream's presentation time stamps. PyAV gives each frame's ``pts`` in
the stream's time base and encodes H.264 (libx264), H.265 (libx265) and MJPEG. See docs/video.md.

Frame times are the presentation times in seconds, ``t = pts * time_base`` (a first frame at 2.9 ms stays
at 2.9 ms; AVI stores frame slots from 0), on the camera's clock; ``session.toml`` offsets them like any
image time. Errors are :class:`~multilog_bpy.imageio.ImageError` naming the file.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path

import numpy as np

from .imageio import ImageError, demosaic, to_bgr8

VIDEO_SUFFIXES = (".mp4", ".mkv", ".avi", ".mov")
MS = Fraction(1, 1000)


def _open(path: Path):
    import av

    if not path.is_file():
        raise ImageError("video not found", path)
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError) as exc:
        raise ImageError(f"video cannot be opened: {exc}", path) from None
    if not container.streams.video:
        container.close()
        raise ImageError("the file holds no video stream", path)
    return container


def _time_s(frame_or_packet, stream) -> float:
    return float(frame_or_packet.pts * stream.time_base)


def video_times(path: str | Path) -> np.ndarray:
    """Presentation times (s, sorted) of every frame, from the packets alone (no decoding)."""
    import av

    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        pts = [p for p in container.demux(stream) if p.pts is not None and p.size > 0]
        times = np.sort(np.array([_time_s(p, stream) for p in pts], dtype=np.float64))
    except av.error.FFmpegError as exc:
        raise ImageError(f"video cannot be read: {exc}", path) from None
    finally:
        container.close()
    if times.size == 0:
        raise ImageError("the video has no frames", path)
    return times


def iter_video_frames(path: str | Path, *, keep: set[int] | None = None, bayer: str | None = None,
                      threads: int = 1) -> Iterator[tuple[int, float, np.ndarray]]:
    """Yield ``(index, t_s, image)`` per frame in presentation order: ``image`` (H, W, 3) uint8 BGR.

    Args:
        keep: frame indices to convert (others are decoded, as the codec needs, but not converted nor
            yielded); None = all. Decoding stops after the last kept index.
        bayer: a raw Bayer pattern (``imageio.BAYER_PATTERNS``) for a mono stream carrying a mosaic.
        threads: decoder threads (1 = the "one core" of the benchmark).
    """
    import av

    path = Path(path)
    container = _open(path)
    last = max(keep) if keep else None
    try:
        stream = container.streams.video[0]
        stream.thread_type = "NONE" if threads <= 1 else "AUTO"
        stream.codec_context.thread_count = max(1, threads)
        for i, frame in enumerate(container.decode(stream)):
            if last is not None and i > last:
                break
            if keep is not None and i not in keep:
                continue
            if bayer:
                img = demosaic(frame.to_ndarray(format="gray"), bayer, path)
            else:
                img = frame.to_ndarray(format="bgr24")
            yield i, _time_s(frame, stream), to_bgr8(img, path)
    except av.error.FFmpegError as exc:
        raise ImageError(f"video cannot be decoded: {exc}", path) from None
    finally:
        container.close()


class _Cursor:
    """An open decoder of one video, positioned after frame ``index`` (frames are asked for in order)."""

    def __init__(self, path: Path):
        self.frames = iter_video_frames(path)
        self.index = -1
        self.image: np.ndarray | None = None


_cursors: dict[Path, _Cursor] = {}
_lock = threading.Lock()


def read_video_frame(path: str | Path, index: int) -> np.ndarray:
    """Frame ``index`` (0-based, presentation order) of a video as (H, W, 3) uint8 BGR.

    Sequential requests (annotate walks a camera's frames in time order) continue one open decoder per file
    (each frame decoded once); a request behind the decoder reopens the file. ImageError past the end."""
    path = Path(path).resolve()
    with _lock:
        cur = _cursors.get(path)
        if cur is None or index < cur.index:
            cur = _cursors[path] = _Cursor(path)
        while cur.index < index:
            nxt = next(cur.frames, None)
            if nxt is None:
                del _cursors[path]
                raise ImageError(f"the video has {cur.index + 1} frames, frame {index} asked for", path)
            cur.index, _, cur.image = nxt
        assert cur.image is not None
        return cur.image.copy()


def write_video(path: str | Path, frames, times_s, *, codec: str = "libx264", crf: int = 18) -> Path:
    """Encode BGR uint8 frames with presentation times ``times_s`` (s, increasing; 1 ms resolution) into
    ``path`` (container from the suffix): the tests' and the studio's raw-export writer."""
    import av
    from av.video.stream import VideoStream

    from .fileio import atomic_path

    path = Path(path)
    frames = list(frames)
    h, w = frames[0].shape[:2]
    steps = np.diff(np.asarray(times_s, dtype=np.float64))
    rate = max(1, int(round(1.0 / float(np.median(steps))))) if steps.size else 1  # the encoder's nominal rate
    with atomic_path(path) as tmp:
        out = av.open(str(tmp), "w", format={".mp4": "mp4", ".mkv": "matroska", ".avi": "avi",
                                            ".mov": "mov"}[path.suffix.lower()])
        try:
            stream = out.add_stream(codec, rate=rate)
            if not isinstance(stream, VideoStream):  # a video codec name gives a video stream
                raise ImageError(f"codec {codec!r} is not a video codec", path)
            stream.width, stream.height = w, h
            stream.codec_context.time_base = MS  # frame pts in ms (rate is only nominal)
            stream.time_base = MS  # the muxer may change it when it writes the header: frames keep MS
            stream.pix_fmt = "yuvj420p" if codec == "mjpeg" else "yuv420p"
            if codec in ("libx264", "libx265"):
                stream.options = {"crf": str(crf), "preset": "veryfast"}
            for img, t in zip(frames, times_s, strict=True):
                vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
                vf.pts = int(round(float(t) * 1000))
                vf.time_base = MS
                for p in stream.encode(vf):
                    out.mux(p)
            for p in stream.encode():
                out.mux(p)
        finally:
            out.close()
    return path
