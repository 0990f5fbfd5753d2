"""The training losses: the spatiotemporal term L_ST over forward-kinematics positions and the
discriminator's noisy targets (docs/research-log.md#lst-scale for why L_ST is unit-free)."""

from __future__ import annotations

import torch

from animgan.core import skeleton as sk
from animgan.model.config import TrainConfig
from animgan.ops import contacts


def hold_last(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Frames past each clip's length repeat its last valid frame (as the real windows do)."""
    length = mask.sum(1).long().clamp_min(1)
    t = torch.arange(x.shape[1], device=x.device)
    idx = torch.minimum(t[None, :], (length - 1)[:, None])
    return torch.gather(x, 1, idx.view(*idx.shape, *([1] * (x.dim() - 2))).expand_as(x))


def phi(a: torch.Tensor, b: torch.Tensor, w: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Weighted mean squared distance of positions a, b (B, T, 21, 3) and of their velocities,
    over the valid frames; w (B, 21) joint weights with mean 1."""

    def wmse(d: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        per = (d**2).sum(-1) * w[:, None, :]  # (B, T', 21)
        return (per.mean(-1) * m).sum() / m.sum().clamp_min(1.0)

    pos = wmse(a - b, mask)
    if a.shape[1] < 2:
        return pos
    vel = wmse((a[:, 1:] - a[:, :-1]) - (b[:, 1:] - b[:, :-1]), mask[:, 1:])
    return pos + vel


def st_loss(
    real_pos: torch.Tensor,
    fake_pos: torch.Tensor,
    w: torch.Tensor,
    mask: torch.Tensor,
    lambda1: float,
    lambda2: float,
    scale: float = 1.0,
    follow: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(L_ST, conditioning term, smoothness term) - see the module docstring; both terms are
    divided by `scale` (the data's pose spread in m^2, so they are unit-free).  `follow`: the
    positions the conditioning term holds to the reference, when not `fake_pos` itself."""
    held = fake_pos if follow is None else follow
    cond = phi(real_pos, held, w, mask) / scale if lambda1 > 0 else fake_pos.new_zeros(())
    if fake_pos.shape[1] >= 2:
        smooth = phi(fake_pos[:, 1:], fake_pos[:, :-1], w, mask[:, 1:]) / scale
    else:
        smooth = fake_pos.new_zeros(())
    return lambda1 * cond + lambda2 * smooth, cond, smooth


_FEET = list(sk.FOOT_JOINTS)
# each foot joint's height in the rest pose (m): a foot joint within CONTACT_HEIGHT_M of it is on
# the ground (as model/metrics.foot_contact says)
_FOOT_REST = torch.from_numpy(sk.rest_positions()[_FEET, 1])


def contact_mask(real_pos: torch.Tensor, root: torch.Tensor) -> torch.Tensor:
    """(B, T, 4) 1.0 where the reference's foot joint (sk.FOOT_JOINTS) is on the ground: its world
    height (root height + hip-relative height) within CONTACT_HEIGHT_M of its rest height."""
    rest = _FOOT_REST.to(real_pos.device, real_pos.dtype)
    world = root[..., 1:2].to(real_pos.dtype) + real_pos[..., _FEET, 1]
    return (world < rest + contacts.CONTACT_HEIGHT_M).to(real_pos.dtype)


def foot_loss(
    real_pos: torch.Tensor,
    fake_pos: torch.Tensor,
    root: torch.Tensor,
    mask: torch.Tensor,
    scale: float = 1.0,
    root_offset: torch.Tensor | None = None,
) -> torch.Tensor:
    """Where the reference's foot is planted, G's foot stays where the reference's is (squared
    distance of hip-relative positions over those frames, divided by `scale` like phi).  Samples
    keep the reference's root track, so this keeps their feet on the ground and still (MDM's
    foot-contact loss, Tevet et al. 2022, with the reference's contacts as the labels).  With
    `root_offset` (B, T, 3), G's move of that track, the feet are compared in the world."""
    c = contact_mask(real_pos, root) * mask[..., None]
    fake_feet = fake_pos[..., _FEET, :] + (0.0 if root_offset is None else root_offset[..., None, :])
    d2 = ((fake_feet - real_pos[..., _FEET, :]) ** 2).sum(-1)
    return (d2 * c).sum() / c.sum().clamp_min(1.0) / scale


def d_targets(
    n_real: int, n_fake: int, cfg: TrainConfig, gen: torch.Generator, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """Noisy labels: real ~ U(real_low, real_high), fake 0; each flipped with prob flip_prob."""
    real = cfg.real_low + (cfg.real_high - cfg.real_low) * torch.rand(n_real, generator=gen)
    fake = torch.zeros(n_fake)
    flip_r = torch.rand(n_real, generator=gen) < cfg.flip_prob
    flip_f = torch.rand(n_fake, generator=gen) < cfg.flip_prob
    real = torch.where(flip_r, torch.zeros_like(real), real)
    fake = torch.where(flip_f, torch.full_like(fake, 0.9), fake)
    return real.to(device), fake.to(device)
