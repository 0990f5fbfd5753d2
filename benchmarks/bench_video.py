"""Video throughput: video seconds processed per wall second on the shared tai chi video, and
milliseconds per model call (detector, landmark lite/full) with onnxruntime on this machine.
The reference in the same run is decoding alone (OpenCV reading every frame)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared"
VIDEO = SHARED / "data" / "video" / "hybrik_taiji.mp4"
MODELS = SHARED / "models"
COLUMNS = ["case", "video_s", "wall_s", "cpu_s", "video_s_per_wall_s", "ms_per_call"]


def _timed(fn, n):
    fn()
    w = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        w.append(time.perf_counter() - t)
    return float(np.median(w) * 1e3)


def run(quick: bool) -> list[dict]:
    try:
        import cv2

        from animgan.adapters import video
        from animgan.adapters import video_pose as vp
    except ImportError as e:
        return [{"case": "video", "wall_s": None, "wall_s_error": f"not installed: {e}"}]
    if not VIDEO.is_file() or not MODELS.is_dir():
        return [{"case": "video", "wall_s": None, "wall_s_error": "shared video/models absent"}]
    cap = cv2.VideoCapture(str(VIDEO))
    fps = cap.get(cv2.CAP_PROP_FPS)
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    t0 = time.perf_counter()
    while cap.read()[0]:
        pass
    decode = time.perf_counter() - t0
    seconds = 8.0 if quick else n / fps
    rows = [
        {
            "case": "decode only (reference)",
            "video_s": round(n / fps, 2),
            "wall_s": round(decode, 2),
            "video_s_per_wall_s": round(n / fps / decode, 2),
        }
    ]
    w0, c0 = time.perf_counter(), time.process_time()
    takes = list(video.read_takes(VIDEO, models_dir=str(MODELS), max_seconds=seconds))
    w, c = time.perf_counter() - w0, time.process_time() - c0
    rows.append(
        {
            "case": f"pose + tracking, lite, {len(takes)} take(s)",
            "video_s": round(seconds, 2),
            "wall_s": round(w, 2),
            "cpu_s": round(c, 2),
            "video_s_per_wall_s": round(seconds / w, 2),
        }
    )
    m = vp.PoseModels(str(MODELS))
    cap = cv2.VideoCapture(str(VIDEO))
    ok, bgr = cap.read()
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    crop = m.detect(rgb)[0][0]
    k = 10 if quick else 40
    rows.append(
        {"case": "detector call (letterbox+run+decode+NMS)", "ms_per_call": round(_timed(lambda: m.detect(rgb), k), 1)}
    )
    rows.append(
        {
            "case": "landmark lite call (warp+run+decode)",
            "ms_per_call": round(_timed(lambda: m.landmarks(rgb, crop), k), 1),
        }
    )
    return rows


def summarize(rows: list[dict]) -> dict:
    return {
        "lines": [
            f"{r['case']}: " + ", ".join(f"{k}={v}" for k, v in r.items() if k != "case" and v is not None)
            for r in rows
        ]
    }
