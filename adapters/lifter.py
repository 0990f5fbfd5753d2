"""The 2D -> 3D keypoint lifter as the 2D-keypoint adapters run it: the exported ONNX model
(trained by `animgan train-lifter`, `animgan.pipeline.lifting`) under onnxruntime, so reading
needs no torch."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from animgan.core import onnx
from animgan.ops.pose2d import INPUT_NAME, N_OUT, OUTPUT_NAME, OUTPUT_POINTS, normalise_2d, windows


class Lifter:
    """The exported lifter under onnxruntime; one session per process and model file."""

    def __init__(self, path: str | Path, threads: int = 1):
        self.path = str(Path(path).resolve())
        self.session = onnx.session(path, threads, what="lifter")
        meta = self.session.get_modelmeta().custom_metadata_map
        if meta.get("animgan") != "lifter" or meta.get("output_points", "").split(",") != list(OUTPUT_POINTS):
            raise ValueError(f"{path}: not an animgan lifter (or one for another skeleton)")
        self.window = int(meta["window"])
        self.fps = float(meta["fps"])

    def run(self, x: np.ndarray, batch: int = 8192) -> np.ndarray:
        """Normalised windows (N, W, 56) -> (N, 25, 3) hip-relative points."""
        outs = [
            self.session.run([OUTPUT_NAME], {INPUT_NAME: np.ascontiguousarray(x[i : i + batch], np.float32)})[0]
            for i in range(0, len(x), batch)
        ]
        return np.concatenate(outs) if outs else np.zeros((0, N_OUT, 3), np.float32)

    def lift(self, kp: np.ndarray) -> np.ndarray:
        """A track of COCO-18 keypoints (T, 18, 3) at the lifter's rate -> (T, 25, 3) points
        relative to the hips (upright camera frame, metres); windows repeat the edge frames."""
        kp = np.asarray(kp, dtype=np.float64)
        return self.run(normalise_2d(kp[windows(len(kp), self.window)]))
