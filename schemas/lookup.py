"""One clip's motion read from a build by its seq_id: what the exporters (`animgan export-bvh`,
`animgan export-gltf`) write out."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.compute as pc

from animgan.core import skeleton as sk
from animgan.schemas import manifest as mf
from animgan.schemas.shards import frames_array

COLUMNS = ["seq_id", "rotations", "root_position", "fps"]


@dataclass(frozen=True)
class ClipMotion:
    """A clip's motion as the shards hold it: local rotations (T, 21, 4) w, x, y, z and the hips
    position (T, 3) in metres, float32, played at `fps`."""

    seq_id: str
    rotations: np.ndarray
    root_position: np.ndarray
    fps: float

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])


def clip_motion(out: str | Path, seq_id: str) -> ClipMotion | None:
    """The clip `seq_id` of the build in `out` (read through the manifest, so hashes are checked),
    or None when the build has no such clip.  A folder that is not a build raises ManifestError."""
    t = mf.read_table(mf.snapshot(Path(out)), columns=COLUMNS)
    hit = t.filter(pc.equal(t.column("seq_id"), seq_id))
    if hit.num_rows == 0:
        return None
    rot = frames_array(hit.column("rotations"), 0, 4 * sk.N_JOINTS).reshape(-1, sk.N_JOINTS, 4)
    root = frames_array(hit.column("root_position"), 0, 3)
    return ClipMotion(seq_id, rot, root, float(hit.column("fps")[0].as_py()))
