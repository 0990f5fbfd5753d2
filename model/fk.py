"""Differentiable forward kinematics of the canonical skeleton (torch twin of ops/kinematics.py).

The discriminator sees joint positions, not quaternions (paper, Architecture: "joint coordinates
w.r.t. the hip position, calculated based on the rotation matrices and the standard character limb
lengths"), and the spatiotemporal loss compares positions; both need gradients through FK.
Conventions match `animgan.ops.kinematics.forward_kinematics`: (w, x, y, z) local quaternions
(normalised here, as scipy does there), the root joint placed at `root_position`, each child at
parent position + parent world rotation @ OFFSETS[child].
"""

from __future__ import annotations

import numpy as np
import torch

from animgan.core import skeleton as sk
from animgan.ops import quaternion

_OFFSETS = torch.tensor(sk.OFFSETS, dtype=torch.float64)
_END_JOINTS = tuple(sk.END_SITES)
_END_OFFSETS = torch.tensor(np.stack([sk.END_SITES[j] for j in _END_JOINTS]), dtype=torch.float64)


def quat_to_matrix(q: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """(..., 4) (w, x, y, z) quaternions, any norm -> (..., 3, 3) rotation matrices."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(eps)
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    rows = (
        1 - 2 * (yy + zz),
        2 * (xy - wz),
        2 * (xz + wy),
        2 * (xy + wz),
        1 - 2 * (xx + zz),
        2 * (yz - wx),
        2 * (xz - wy),
        2 * (yz + wx),
        1 - 2 * (xx + yy),
    )
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of (..., 4) (w, x, y, z) quaternions: b's rotation, then a's
    (ops.quaternion.multiply's formula, on tensors)."""
    return torch.stack(quaternion.product_terms(a.unbind(-1), b.unbind(-1)), dim=-1)


def rotation_6d(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternions -> (..., 6): the first two columns of the rotation matrix, the
    continuous representation of Zhou et al. 2019 (q and -q give the same six numbers)."""
    m = quat_to_matrix(q)
    return m[..., :, :2].transpose(-1, -2).reshape(q.shape[:-1] + (6,))


def global_rotations(rotations: torch.Tensor) -> torch.Tensor:
    """(..., 21, 4) local quaternions -> (..., 21, 3, 3) world rotations."""
    local = quat_to_matrix(rotations)
    out: list[torch.Tensor] = []
    for j, p in enumerate(sk.PARENTS):  # 21 joints; each step is batched over everything else
        out.append(local[..., j, :, :] if p < 0 else out[p] @ local[..., j, :, :])
    return torch.stack(out, dim=-3)


def forward_kinematics(
    rotations: torch.Tensor, root_position: torch.Tensor | None = None, with_end_sites: bool = False
) -> torch.Tensor:
    """World joint positions (..., 21, 3); without `root_position` the hips sit at the origin
    (the hips-relative coordinates the discriminator takes).  With `with_end_sites`, the five End
    Sites follow (..., 26, 3)."""
    g = global_rotations(rotations)
    offsets = _OFFSETS.to(device=rotations.device, dtype=rotations.dtype)
    root = (
        torch.zeros(rotations.shape[:-2] + (3,), dtype=rotations.dtype, device=rotations.device)
        if root_position is None
        else root_position.to(rotations.dtype)
    )
    pos: list[torch.Tensor] = []
    for j, p in enumerate(sk.PARENTS):
        pos.append(root if p < 0 else pos[p] + (g[..., p, :, :] @ offsets[j].unsqueeze(-1)).squeeze(-1))
    out = torch.stack(pos, dim=-2)
    if not with_end_sites:
        return out
    ends = _END_OFFSETS.to(device=rotations.device, dtype=rotations.dtype)
    idx = list(_END_JOINTS)
    tips = out[..., idx, :] + (g[..., idx, :, :] @ ends.unsqueeze(-1)).squeeze(-1)
    return torch.cat([out, tips], dim=-2)
