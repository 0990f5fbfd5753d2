"""Forward kinematics of the MMM reference model (pure functions over a `Model` tree, MMM axes):
the root rotation, the joints' axis rotations and the world positions and rotations of the nodes.
The model is loaded, and its conventions are set out, in `animgan.adapters.mmm`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Model:
    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets_m: np.ndarray  # (N, 3) at a 1 m body
    rotations: np.ndarray  # (N, 3, 3) fixed local rotations
    axes: tuple[np.ndarray | None, ...]
    index: dict[str, int] = field(hash=False, compare=False)

    def dof_names(self) -> list[str]:
        return [n for n, a in zip(self.names, self.axes) if a is not None]


def root_matrix(rpy: np.ndarray) -> np.ndarray:
    """(F, 3) roll, pitch, yaw -> (F, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return Rotation.from_euler("ZYX", np.asarray(rpy)[:, ::-1]).as_matrix()


def forward_kinematics(
    model: Model, q: dict[str, np.ndarray], root_pos_m: np.ndarray, root_rpy: np.ndarray, height_m: float
) -> tuple[np.ndarray, list[np.ndarray]]:
    """World positions (F, N, 3) metres and rotations (N arrays of (F, 3, 3)) of the model's
    nodes, MMM axes.  `q` maps DOF names to (F,) angles; absent DOFs stay at zero.  Loops over
    nodes only; a node that neither turns nor carries a fixed rotation shares its parent's array."""
    F = len(root_pos_m)
    pos = np.empty((F, len(model.names), 3))
    rot: list[np.ndarray] = []
    eye = np.eye(3)
    for i, (p, ax) in enumerate(zip(model.parents, model.axes)):
        local = model.rotations[i]
        if p < 0:
            pos[:, i] = root_pos_m
            g = root_matrix(root_rpy) @ local
        else:
            off = model.offsets_m[i] * height_m
            pos[:, i] = pos[:, p] + rot[p] @ off if off.any() else pos[:, p]
            g = rot[p] if np.array_equal(local, eye) else rot[p] @ local
        if ax is not None:
            angle = q.get(model.names[i])
            if angle is not None:
                g = g @ axis_rotation(ax, angle)
        rot.append(g)
    return pos, rot


def axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations by `angle` (F,) about a fixed unit axis (Rodrigues)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)
