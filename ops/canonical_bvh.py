"""The canonical skeleton as a BVH (`animgan.formats.bvh.Bvh`) and back: metres, Y up, ZXY Euler
channels, the root's position channels carrying the hips' absolute position."""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.core import skeleton as sk
from animgan.formats.bvh import Bvh, BvhFormatError
from animgan.ops.bvh_kinematics import local_transforms
from animgan.ops.quaternion import make_continuous

CANONICAL_ROOT_CHANNELS = ["xposition", "yposition", "zposition", "zrotation", "xrotation", "yrotation"]
CANONICAL_CHANNELS = ["zrotation", "xrotation", "yrotation"]


def canonical_hierarchy() -> tuple[list[str], list[int], np.ndarray, list[bool]]:
    """The canonical skeleton as BVH nodes (joints and their End Sites), parents first."""
    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    is_end: list[bool] = []
    index: dict[int, int] = {}

    def add(j, parent_node):
        index[j] = len(names)
        names.append(sk.JOINTS[j])
        parents.append(parent_node)
        offsets.append(sk.OFFSETS[j])
        is_end.append(False)
        me = index[j]
        for c in sk.children(j):
            add(c, me)
        if j in sk.END_SITES:
            names.append(sk.JOINTS[j] + "_EndSite")
            parents.append(me)
            offsets.append(sk.END_SITES[j])
            is_end.append(True)

    add(0, -1)
    return names, parents, np.array(offsets), is_end


def clip_to_bvh(rotations: np.ndarray, root_position: np.ndarray, fps: float = 5.0) -> Bvh:
    """A canonical clip as a BVH (metres, Y up, Frame Time 1/fps), ZXY Euler channels."""
    names, parents, offsets, is_end = canonical_hierarchy()
    order = [sk.INDEX[n] for n, e in zip(names, is_end) if not e]
    q = np.asarray(rotations, dtype=np.float64)[:, order]
    T = q.shape[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal lock: the angles are still a valid decomposition
        eul = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_euler("ZXY", degrees=True)
    eul = eul.reshape(T, len(order), 3)
    motion = np.concatenate([np.asarray(root_position, dtype=np.float64), eul.reshape(T, -1)], axis=1)
    channels = [
        [] if e else (CANONICAL_ROOT_CHANNELS if p < 0 else CANONICAL_CHANNELS) for p, e in zip(parents, is_end)
    ]
    offs = offsets.copy()
    offs[0] = 0.0  # root position channels carry the absolute hips position
    return Bvh(names, parents, offs, channels, is_end, 1.0 / fps, motion)


def bvh_to_canonical(bvh: Bvh) -> tuple[np.ndarray, np.ndarray]:
    """Read back a file written by clip_to_bvh: (rotations (T, 21, 4), root (T, 3))."""
    rot, trans = local_transforms(bvh)
    idx = {n: i for i, n in enumerate(bvh.names)}
    try:
        cols = [idx[n] for n in sk.JOINTS]
    except KeyError as e:
        raise BvhFormatError(f"not a canonical animgan BVH: no joint {e}") from None
    m = rot[:, cols]
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat(scalar_first=True).reshape(len(m), sk.N_JOINTS, 4)
    return make_continuous(q), trans[:, cols[0]]
