"""Plain typed records passed between adapters, the retargeting stage and the shard writer."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


# The splits and their cumulative shares (80/10/10): the `split` column's values.
SPLIT_SHARES = (("train", 0.8), ("val", 0.9), ("test", 1.0))


@dataclass
class Provenance:
    """Where a take came from and what is known about it."""
    source: str                      # adapter name, e.g. "bvh"
    dataset: str                     # e.g. "bandai-namco-1", "cmu", or the folder name
    source_path: str
    source_sha256: str
    label: str | None = None
    style: str | None = None
    subject: str | None = None
    text: list[str] = field(default_factory=list)
    tags: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)
    track: int = 0                   # person index within the source file
    group_id: str | None = None      # shared by the people of one interaction


@dataclass
class Take:
    """What an adapter hands to the retargeting stage.

    `points` are world positions in metres, Y up, of named body points (see
    `animgan.ops.retarget.BODY_POINTS`), each (T, 3), NaN where not observed.  `times` are the
    frame times in seconds (need not be uniform).  `foot_pitch` is how far (radians) the
    source's ankle -> ball of the foot points below horizontal when the foot stands flat, where
    the source knows it (a rig's standing rest pose); None lets retargeting estimate it from
    the take (`ops.retarget.flat_foot_pitch`)."""
    points: dict[str, np.ndarray]
    times: np.ndarray
    source_fps: float
    provenance: Provenance
    warnings: list[str] = field(default_factory=list)
    foot_pitch: float | None = None


@dataclass
class Clip:
    """A canonical clip: 5 fps, at most 300 frames, normalised to start at the origin facing +Z."""
    seq_id: str
    rotations: np.ndarray            # (T, 21, 4) float32, local unit quaternions (w, x, y, z)
    root_position: np.ndarray        # (T, 3) float32, metres
    start_time: float                # seconds into the source take
    clip_index: int
    n_clips_in_take: int
    source_fps: float
    provenance: Provenance
    fps: float = 5.0
    kind: str = "real"
    parents: list[str] = field(default_factory=list)
    operator: str | None = None
    split: str = "train"

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])
