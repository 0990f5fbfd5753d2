"""The canonical skeleton as a glTF skeleton animation (`animgan.formats.gltf.SkeletonAnimation`):
the BVH export's hierarchy (joints and their End Sites, `ops.canonical_bvh.canonical_hierarchy`),
metres, Y up, the rest pose (T-pose facing +Z) as the nodes' rest translations."""

from __future__ import annotations

import numpy as np

from animgan.core import skeleton as sk
from animgan.formats.gltf import SkeletonAnimation
from animgan.ops.canonical_bvh import canonical_hierarchy

WXYZ_TO_XYZW = [1, 2, 3, 0]


def clip_to_gltf(
    rotations: np.ndarray, root_position: np.ndarray, fps: float = 5.0, name: str = "clip"
) -> SkeletonAnimation:
    """A canonical clip (local rotations (T, 21, 4) w, x, y, z; hips position (T, 3)) as a glTF
    skeleton animation: a rotation channel per joint, the End Sites as still leaf nodes."""
    names, parents, offsets, is_end = canonical_hierarchy()
    joints = [i for i, e in enumerate(is_end) if not e]
    q = np.asarray(rotations, dtype=np.float64)[:, [sk.INDEX[names[i]] for i in joints]]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)  # float32 shards: unit to float32 precision only
    return SkeletonAnimation(
        names=names,
        parents=parents,
        offsets=offsets,  # the root's rest translation is the rest hips height; its channel moves it
        animated=joints,
        rotations=q[..., WXYZ_TO_XYZW],
        root_translation=np.asarray(root_position, dtype=np.float64),
        fps=float(fps),
        name=name,
    )
