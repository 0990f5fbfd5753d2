"""Forward kinematics of the canonical skeleton, vectorised over frames."""

from __future__ import annotations

import numpy as np

from animgan.core import skeleton as sk
from animgan.ops import quaternion as quat

# (point, parent point) of the figure a drawing shows: the 21 joints' bones, then one bone to
# each End Site (points 21.., in forward_kinematics(with_end_sites=True)'s order)
FIGURE_BONES: list[tuple[int, int]] = [(j, p) for j, p in enumerate(sk.PARENTS) if p >= 0] + [
    (sk.N_JOINTS + k, j) for k, j in enumerate(sk.END_SITES)
]


def global_rotations(rotations: np.ndarray) -> np.ndarray:
    """(T, 21, 4) local quaternions -> (T, 21, 3, 3) world rotation matrices."""
    local = quat.to_matrix(np.asarray(rotations, dtype=np.float64))
    out = np.empty_like(local)
    for j, p in enumerate(sk.PARENTS):  # 21 joints, each step vectorised over frames
        out[:, j] = local[:, j] if p < 0 else out[:, p] @ local[:, j]
    return out


def forward_kinematics(rotations: np.ndarray, root_position: np.ndarray, with_end_sites: bool = False) -> np.ndarray:
    """World joint positions (T, 21, 3) of the canonical skeleton; the root is placed at
    `root_position`.  With `with_end_sites`, the five End Sites follow (T, 26, 3)."""
    return world_pose(rotations, root_position, with_end_sites)[1]


def world_pose(
    rotations: np.ndarray, root_position: np.ndarray, with_end_sites: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(world rotations (T, 21, 3, 3), world positions as forward_kinematics gives them), from
    one pass for callers that need both."""
    g = global_rotations(rotations)
    pos = np.empty(g.shape[:2] + (3,))
    for j, p in enumerate(sk.PARENTS):
        if p < 0:
            pos[:, j] = root_position
        else:
            pos[:, j] = pos[:, p] + g[:, p] @ sk.OFFSETS[j]
    if not with_end_sites:
        return g, pos
    ends = [pos[:, j] + g[:, j] @ off for j, off in sk.END_SITES.items()]
    return g, np.concatenate([pos, np.stack(ends, axis=1)], axis=1)
