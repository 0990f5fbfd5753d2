"""Per-feature mean and std of a built data set, as HumanML3D's Mean.npy / Std.npy are used: a
model normalises its inputs with them.  Fitted on the train split's clips only, so nothing of
val or test leaks into a normaliser, and recorded in the manifest (`statistics`)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from animgan.core import skeleton as sk
from animgan.pipeline.rows import frames_flat

# feature -> (column, width, what it is)
FEATURES = {
    "rotations": ("rotations", sk.N_JOINTS * 4, "local quaternions (w, x, y, z) per joint, as stored"),
    "root_velocity": ("root_position", 3, "root displacement per second between consecutive frames, m/s"),
    "joint_positions": ("joint_positions", sk.N_JOINTS * 3, "world joint positions (x, y, z) per joint, m"),
}


class FeatureStats:
    """Streaming sums (float64) over the tables added; `result()` gives mean and std per value."""

    def __init__(self, fps: float):
        self.fps = float(fps)
        self.n = {k: 0 for k in FEATURES}
        self.sum = {k: np.zeros(w) for k, (_, w, _) in FEATURES.items()}
        self.sq = {k: np.zeros(w) for k, (_, w, _) in FEATURES.items()}
        self.clips = 0

    def add(self, table: pa.Table) -> None:
        self.merge(self.sums(table))

    def sums(self, table: pa.Table) -> dict:
        """One table's counts and sums: merge() adds them (the build's workers sum their rows and
        this process adds them in the order add() would have: the same floats)."""
        out: dict = {"clips": table.num_rows}
        for name, (column, width, _) in FEATURES.items():
            x, starts = frames_flat(table.column(column), width)
            x = x.astype(np.float64)
            if name == "root_velocity":  # differences within a clip, never across two
                inner = np.ones(len(x), dtype=bool)
                inner[starts[:-1][starts[:-1] < len(x)]] = False
                x = (np.diff(x, axis=0, prepend=x[:1]) * self.fps)[inner]
            out[name] = (len(x), x.sum(axis=0), np.square(x).sum(axis=0))
        return out

    def merge(self, sums: dict) -> None:
        self.clips += sums["clips"]
        for name in FEATURES:
            n, total, sq = sums[name]
            self.n[name] += n
            self.sum[name] += total
            self.sq[name] += sq

    def result(self) -> dict:
        out = {"fitted_on": "train split, the clips kept (kind real)", "clips": self.clips}
        for name, (_, width, doc) in FEATURES.items():
            n = self.n[name]
            mean = self.sum[name] / n if n else np.zeros(width)
            var = np.maximum(self.sq[name] / n - mean**2, 0.0) if n else np.zeros(width)
            out[name] = {
                "doc": doc,
                "values": n,
                "mean": [round(float(v), 6) for v in mean],
                "std": [round(float(v), 6) for v in np.sqrt(var)],
            }
        return out
