"""Video frames decoded with OpenCV and sampled by time: the file opened and checked, frames picked by time.

Frames in between are only grabbed (cap.grab: the codec still decodes them, inter-frame compression
needs that, but the conversion to BGR and the copy are skipped) and never retrieved.  Used by
`animgan.adapters.video`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from animgan.adapters.base import AdapterError
from animgan.core import limits


def open_video(path: Path):
    """An opened cv2.VideoCapture and (fps, width, height, frame count); AdapterError if the
    file is not a video OpenCV can decode."""
    import cv2

    if not path.is_file():
        raise AdapterError(path, "no such file")
    if path.stat().st_size == 0:
        raise AdapterError(path, "empty file")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise AdapterError(path, "not a video OpenCV can open (unknown container or codec, or a damaged file)")
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    why = limits.rate_problem(fps, "the video's frame rate") or (
        f"the video reports a size of {w}x{h}: not usable" if w <= 0 or h <= 0 else None
    )
    if why:
        cap.release()
        raise AdapterError(path, why)
    return cap, fps, w, h, n


def sample_frames(
    cap, fps: float, sample_fps: float, max_seconds: float | None, info: dict
) -> Iterator[tuple[float, np.ndarray]]:
    """(time, RGB frame) at about `sample_fps`, chosen by frame time; skipped frames are
    grabbed but not retrieved.  Fills `info` with the frame range used and the frames read."""
    import cv2

    step = max(1.0, fps / sample_fps) if sample_fps > 0 else 1.0
    next_pick, i, first, last = 0.0, -1, None, None
    while True:
        if max_seconds is not None and (i + 1) / fps >= max_seconds:
            break
        if not cap.grab():
            break
        i += 1
        if i + 1e-9 < next_pick:
            continue
        ok, bgr = cap.retrieve()
        if not ok or bgr is None:
            break
        next_pick += step
        while next_pick <= i:
            next_pick += step
        first = i if first is None else first
        last = i
        info["sampled"] = info.get("sampled", 0) + 1
        yield i / fps, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    info["grabbed"] = i + 1
    info["frame_range"] = [first, last]
