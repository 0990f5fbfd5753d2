"""STC-GAN training (paper, Problem Formulation, Spatiotemporal Conditioning, Implementation
Details) and the C-GAN baseline (`model="cgan"`: same networks, conditioned on the action label).

Losses
* D: BCE with logits.  Real pairs are (clip window, its own condition); fakes are G's output for
  that condition; synthetic hard negatives (their own condition) are extra fakes weighted by
  `neg_weight`.  Noisy labels (Salimans et al. 2016): real targets uniform in
  [real_low, real_high], and with probability `flip_prob` a target is flipped.
* G: the non-saturating form -log D(G(z|x)) of the paper's log(1 - D(G(z|x))) (same fixed point,
  usable gradients early on; Goodfellow et al. 2014), plus L_ST.
* L_ST = lambda1 * phi(x, y~) + lambda2 * phi(y~_{t-1}, y~_t): phi = main-joint-weighted mean
  squared distance of hips-relative joint positions (FK, metres) plus that of their per-frame
  velocities, divided by the train split's pose spread (`data.pose_spread`, the mean squared
  distance of a joint from the mean pose), so phi is unit-free (about 1 for a generator that
  ignores its reference, 0 for a copy) and lambda in [0, 1] means the same on any corpus
  (why: docs/research-log.md#lst-scale).  The second term, between consecutive generated poses,
  is then |dp|^2 + |dv|^2 (velocity and acceleration): it damps jitter.  The paper's constant
  epsilon has no gradient and is left out.  For the C-GAN there is no reference clip, so its
  lambda1 term is 0 (only smoothness).  Defaults lambda1 = 1.0, lambda2 = 0.0, chosen on val by
  `choose_lambdas` (docs/research-log.md#lambda-sweep).
* C-GAN only, a diversity term: ms_weight * relu(1 - |G(z1) - G(z2)| / ms_target) for two noise
  draws with one label, |.| the mean absolute difference of hips-relative joint positions and
  ms_target the train split's same-label spread (`data.label_spread`): the hinge form of mode
  seeking (Mao et al. 2019, "MSGAN"; DSGAN's clamp, Yang et al. 2019); it stops pushing once the
  samples are as diverse as the data.
Main joints: per-clip weights from OUT/main_joints/main_joints.arrow (ST-NBNN; an augmented clip
takes its first parent's), blended with `main_joint_mix` = 0.25 of equal weights so the rest of the
body is not left to the adversarial term alone; without that file every joint weighs the same
(logged).

Per-model settings (`MODEL_DEFAULTS`): STC-GAN keeps the paper's D (SGD, condition concatenated)
and G dropout 0.5; the C-GAN's D takes the label by projection (networks.Discriminator) and trains
with Adam 2e-4, its G has no dropout, and it adds the diversity term
(docs/research-log.md#cgan-settings).
Optimisers: D SGD lr 0.01 decayed 10% every 10 epochs (the paper's), momentum 0.9 (ST-GCN's; the
paper names none), D dropout 0.1 (`d_dropout`) (docs/research-log.md#optimisers).  G Adam lr 1e-3,
betas (0.5, 0.999), decaying linearly to `g_lr_end` x lr over `lr_decay_epochs` epochs (a fixed
horizon, not the run's length, so a run resumed with more epochs follows the same schedule as one
run straight); the paper's Adam lr 0.1 does not train (docs/research-log.md#optimisers; why 1e-3:
docs/research-log.md#g-learning-rate).
Generator skip path (`g_skip`, networks.Generator): the per-frame [condition | noise] also goes
straight to the output layer beside the BiLSTM's features (docs/research-log.md#generator-skip-path).

Determinism: one seed fixes the initialisation, the window crops (seeded by epoch and clip), the
sampler order (DistributedSampler seeded, also with one process) and the noise (a dedicated
torch.Generator).  Checkpoints hold the RNG states as tensors, so a resumed run continues
bit-identically on CPU.

Checkpoints: RUN/checkpoints/epoch_NNNN.pt and RUN/last.pt, a dict with `format` =
CHECKPOINT_FORMAT, epoch, step, config, vocab, main_joints, fps, G and D state dicts, optimiser
and scheduler states, RNG states and seconds.  They are plain (tensors, numbers, strings, lists,
dicts) and load with torch.load(weights_only=True).

DDP: under torchrun (WORLD_SIZE > 1) the process group is initialised (gloo on CPU, nccl on CUDA),
each rank reads its own part through DistributedSampler, G and D are DDP-wrapped (D is called once
per optimisation step on the concatenated real/fake/negative batch, as DDP requires), and only
rank 0 writes checkpoints and metrics.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from animgan.core.files import atomic_open
from animgan.model import data as mdata
from animgan.model.fk import forward_kinematics
from animgan.model.networks import D_COND_MODES, NOISE_MODES, Discriminator, Generator, sample_noise

log = logging.getLogger("animgan.train")

CHECKPOINT_FORMAT = 1
LAST = "last.pt"
METRICS = "metrics.csv"
VAL_METRICS = "val.csv"
CURVES = "loss_curves.png"
EMBEDDING_COPY = "pose_embedding.onnx"
METRIC_FIELDS = [
    "step",
    "epoch",
    "loss_d",
    "loss_d_real",
    "loss_d_fake",
    "loss_d_neg",
    "loss_g",
    "loss_g_adv",
    "loss_g_ms",
    "loss_st",
    "loss_st_cond",
    "loss_st_smooth",
    "d_real",
    "d_fake",
    "d_neg",
    "lr_g",
    "lr_d",
    "seconds",
]


@dataclass
class TrainConfig:
    model: str = "stc"  # "stc" (reference-conditioned) or "cgan" (label-conditioned)
    label_field: str = "label"  # the C-GAN's condition: "label" (content/action) or "style"
    epochs: int = 30
    batch_size: int = 32
    frames: int = 32  # training window T in frames of the data (6.4 s at 5 fps)
    seed: int = 0
    device: str = "cpu"
    threads: int = 1  # small networks: one thread is fastest on a busy machine
    g_hidden: int = 64
    g_skip: bool = True  # condition + noise also go straight to G's output layer
    noise: str | None = None  # "smooth", "clip" (one draw) or "frame" (iid); None: DEFAULT_NOISE
    d_channels: int = 16  # 16 -> 32 channels: ~4x cheaper than 32 -> 64 on a CPU
    dropout: float | None = None  # G (paper: 0.5 in G and D); None: MODEL_DEFAULTS
    d_dropout: float = 0.1  # D: docs/research-log.md#optimisers (0.5 kept D from learning)
    kt: int = 5
    lambda1: float = 1.0
    lambda2: float = 0.0  # chosen on val (docs/research-log.md#lambda-sweep)
    g_lr: float = 1e-3
    g_beta1: float = 0.5
    g_beta2: float = 0.999
    g_lr_end: float = 0.1
    lr_decay_epochs: int = 100
    d_lr: float | None = None  # None: MODEL_DEFAULTS (STC-GAN: the paper's 0.01)
    d_optim: str | None = None  # "sgd" (paper) or "adam" (betas g_beta1, g_beta2)
    d_cond: str | None = None  # how D takes its condition: "concat" or "projection"
    ms_weight: float | None = None  # weight of the diversity (mode-seeking) term
    ms_target: float = 0.0  # m; 0 = the train split's same-label spread (set at start)
    d_momentum: float = 0.9  # ST-GCN's SGD momentum (the paper names none)
    d_decay_every: int = 10  # paper: 10% every ten epochs
    d_decay: float = 0.9
    real_low: float = 0.8
    real_high: float = 1.0
    flip_prob: float = 0.05
    neg_weight: float = 0.5
    main_joint_mix: float = 0.25  # share of equal weights blended into the ST-NBNN joint weights
    phi_scale: float = 0.0  # m^2 dividing phi; 0 = the train split's pose spread (set at start)
    neg_batch: int = 8
    max_steps_per_epoch: int = 0  # 0 = the whole epoch (tests use a few steps)
    embedding: str | None = None  # default OUT/embedding/pose_embedding.onnx
    shards: str | None = None  # the data set trained on (set by train)
    progress: bool = True
    tensorboard: bool = True

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """A checkpoint's config; settings it predates take the values it was trained with."""
        names = {f.name for f in fields(cls)}
        return cls(**{**BEFORE_SETTING, **{k: v for k, v in d.items() if k in names}})


# "smooth" (a slowly varying AR(1) path) for both models: the best of the three noise modes in
# 12-epoch pilots on Bandai-Namco set 2 (docs/research-log.md#noise).
DEFAULT_NOISE = "smooth"

# Settings that differ between the two models (a None in TrainConfig takes these;
# docs/research-log.md#cgan-settings).  STC-GAN keeps the paper's discriminator (SGD 0.01) and G dropout.
MODEL_DEFAULTS = {
    "stc": {"dropout": 0.5, "d_lr": 0.01, "d_optim": "sgd", "d_cond": "concat", "ms_weight": 0.0},
    "cgan": {"dropout": 0.0, "d_lr": 2e-4, "d_optim": "adam", "d_cond": "projection", "ms_weight": 1.0},
}

# What runs saved before a setting existed did (so their checkpoints load and resume unchanged).
BEFORE_SETTING = {
    "g_skip": False,
    "phi_scale": 1.0,
    "label_field": "label",
    "noise": "frame",
    "d_optim": "sgd",
    "d_cond": "concat",
    "ms_weight": 0.0,
}


# ------------------------------------------------------------------------------------------ losses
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
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(L_ST, conditioning term, smoothness term) - see the module docstring; both terms are
    divided by `scale` (the data's pose spread in m^2, so they are unit-free)."""
    cond = phi(real_pos, fake_pos, w, mask) / scale if lambda1 > 0 else fake_pos.new_zeros(())
    if fake_pos.shape[1] >= 2:
        smooth = phi(fake_pos[:, 1:], fake_pos[:, :-1], w, mask[:, 1:]) / scale
    else:
        smooth = fake_pos.new_zeros(())
    return lambda1 * cond + lambda2 * smooth, cond, smooth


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


# ------------------------------------------------------------------------------------------- setup
@dataclass
class Dist:
    world: int = 1
    rank: int = 0
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str) -> Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return Dist(world, dist.get_rank(), int(os.environ.get("LOCAL_RANK", "0")))


def close_distributed() -> None:
    """Wait for every rank (rank 0 writes the last plots and summary after the others finish),
    then close the process group: a rank that exits with gloo's threads still running aborts
    ("terminate called without an active exception"), which torchrun reports as a failure."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def pick_device(name: str, d: Dist) -> torch.device:
    if name.startswith("cuda"):
        if torch.cuda.is_available():
            return torch.device(f"cuda:{d.local_rank}" if d.world > 1 else name)
        log.warning("cuda asked for but not available: training on the CPU")
    return torch.device("cpu")


def settle_config(cfg: TrainConfig, pose_spread: float, label_spread: float = 0.0) -> TrainConfig:
    """Fill the settings a fresh run takes from its data: phi's scale (the train split's
    pose spread, `data.pose_spread`), the diversity target (`data.label_spread`), the noise
    mode and the per-model defaults (MODEL_DEFAULTS).  They are then kept in the checkpoint,
    so a resumed run uses the same."""
    if cfg.phi_scale <= 0:
        cfg.phi_scale = float(pose_spread)
    cfg.noise = cfg.noise or DEFAULT_NOISE
    for k, v in MODEL_DEFAULTS[cfg.model].items():
        if getattr(cfg, k) is None:
            setattr(cfg, k, v)
    if settled(cfg.ms_weight, "ms_weight") > 0 and cfg.ms_target <= 0:
        if label_spread > 0:
            cfg.ms_target = float(label_spread)
        else:  # no label with two clips: nothing says how far apart two samples should be
            log.warning("no label has two train clips: training without the diversity term")
            cfg.ms_weight = 0.0
    return cfg


_T = TypeVar("_T")


def settled(value: _T | None, name: str) -> _T:
    # a setting that settle_config fills (None before), with _require_settled's error where it is unset
    if value is None:
        raise ValueError(f"config not settled ({name} unset): call settle_config(cfg, pose_spread, label_spread) first")
    return value


def _require_settled(cfg: TrainConfig) -> None:
    missing = [k for k in ("noise", *MODEL_DEFAULTS[cfg.model]) if getattr(cfg, k) is None]
    if not missing and settled(cfg.ms_weight, "ms_weight") > 0 and cfg.ms_target <= 0:
        missing = ["ms_target"]
    if missing or cfg.phi_scale <= 0:
        raise ValueError(
            f"config not settled ({', '.join(missing) or 'phi_scale'} unset): "
            "call settle_config(cfg, pose_spread, label_spread) first"
        )


def build_networks(cfg: TrainConfig, n_labels: int) -> tuple[Generator, Discriminator]:
    _require_settled(cfg)
    torch.manual_seed(cfg.seed)
    g = Generator(cfg.model, n_labels, hidden=cfg.g_hidden, dropout=settled(cfg.dropout, "dropout"), skip=cfg.g_skip)
    d = Discriminator(
        cfg.model,
        n_labels,
        channels=cfg.d_channels,
        dropout=cfg.d_dropout,
        kt=cfg.kt,
        cond_mode=settled(cfg.d_cond, "d_cond"),
    )
    return g, d


def build_optimisers(cfg: TrainConfig, g: torch.nn.Module, d: torch.nn.Module):
    _require_settled(cfg)
    opt_g = torch.optim.Adam(g.parameters(), lr=cfg.g_lr, betas=(cfg.g_beta1, cfg.g_beta2))
    opt_d: torch.optim.Optimizer
    if cfg.d_optim == "adam":
        opt_d = torch.optim.Adam(d.parameters(), lr=settled(cfg.d_lr, "d_lr"), betas=(cfg.g_beta1, cfg.g_beta2))
    else:
        opt_d = torch.optim.SGD(d.parameters(), lr=settled(cfg.d_lr, "d_lr"), momentum=cfg.d_momentum)
    sched_g = torch.optim.lr_scheduler.LinearLR(
        opt_g, start_factor=1.0, end_factor=cfg.g_lr_end, total_iters=max(1, cfg.lr_decay_epochs)
    )
    sched_d = torch.optim.lr_scheduler.StepLR(opt_d, step_size=cfg.d_decay_every, gamma=cfg.d_decay)
    return opt_g, opt_d, sched_g, sched_d


def _plain(obj):
    """Config values as plain JSON-able types (tuples -> lists)."""
    return json.loads(json.dumps(obj))


def save_checkpoint(path: Path, state: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path) as f:
        torch.save(state, f)


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used (missing, damaged, not animgan's)."""


def load_checkpoint(path: str | Path) -> dict:
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except Exception as e:  # torch raises many kinds on a damaged file (RuntimeError, UnpicklingError, EOFError)
        raise CheckpointError(
            f"{path}: damaged or not a checkpoint ({type(e).__name__}: "
            f"{str(e).strip().splitlines()[0][:200] if str(e).strip() else 'unreadable'})"
        ) from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not an animgan STC-GAN checkpoint (format {CHECKPOINT_FORMAT})")
    return ck


class MetricsLog:
    """RUN/metrics.csv (one row per step), plus TensorBoard when it is installed."""

    def __init__(self, run: Path, enabled: bool, resume_step: int | None, tensorboard: bool):
        self.enabled = enabled
        self.path = run / METRICS
        self.tb = None
        if not enabled:
            return
        if resume_step is not None and self.path.is_file():
            # drop rows written after the checkpoint (a run killed mid-epoch), so steps never repeat
            with open(self.path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
            with open(self.path, "w", newline="") as f:
                w = csv.DictWriter(f, METRIC_FIELDS)
                w.writeheader()
                w.writerows(rows)
        else:
            with open(self.path, "w", newline="") as f:
                csv.DictWriter(f, METRIC_FIELDS).writeheader()
        self.file = open(self.path, "a", newline="")
        self.writer = csv.DictWriter(self.file, METRIC_FIELDS)
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(run / "tensorboard"))
            except ImportError:  # tensorboard is optional
                self.tb = None

    def write(self, row: dict) -> None:
        if not self.enabled:
            return
        self.writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        self.file.flush()  # readable while the run goes on
        if self.tb is not None:
            for k, v in row.items():
                if k not in ("step", "epoch"):
                    self.tb.add_scalar(k, v, row["step"])

    def close(self) -> None:
        if self.enabled:
            self.file.close()
            if self.tb is not None:
                self.tb.close()


def _batch_to(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device) for k, v in batch.items()}


def _negative_batch(ds: mdata.WindowDataset, n: int, gen: torch.Generator, device) -> dict | None:
    if len(ds) == 0 or n <= 0:
        return None
    idx = torch.randint(len(ds), (n,), generator=gen).tolist()
    items = [ds[i] for i in idx]
    return {k: torch.as_tensor(np.stack([it[k] for it in items])).to(device) for k in items[0]}


# ------------------------------------------------------------------------------------------- steps
def train_step(batch: dict, neg: dict | None, g, d, opt_g, opt_d, cfg: TrainConfig, gen: torch.Generator) -> dict:
    """One D update then one G update; returns the step's metrics (floats)."""
    rot, codes, labels, mask, w = batch["rotations"], batch["codes"], batch["label"], batch["mask"], batch["weights"]
    B, T = rot.shape[:2]
    device = rot.device
    noise = settled(cfg.noise, "noise")
    z = sample_noise(B, T, gen, noise).to(device)
    fake = hold_last(g(codes, labels, z), mask)

    # --- D: one call on [real | fake | negatives] (DDP needs one forward per backward)
    parts = [(rot, codes, labels, mask), (fake.detach(), codes, labels, mask)]
    if neg is not None:
        parts.append((neg["rotations"], neg["codes"], neg["label"], neg["mask"]))
    cat = [torch.cat(x) for x in zip(*parts)]
    logits = d(*cat)
    t_real, t_fake = d_targets(B, B, cfg, gen, device)
    l_real = F.binary_cross_entropy_with_logits(logits[:B], t_real)
    l_fake = F.binary_cross_entropy_with_logits(logits[B : 2 * B], t_fake)
    l_neg = (
        F.binary_cross_entropy_with_logits(logits[2 * B :], torch.zeros_like(logits[2 * B :]))
        if neg is not None
        else logits.new_zeros(())
    )
    loss_d = l_real + l_fake + cfg.neg_weight * l_neg
    opt_d.zero_grad(set_to_none=True)
    loss_d.backward()
    opt_d.step()

    # --- G: fool the updated D, plus the spatiotemporal term
    logit_g = d(fake, codes, labels, mask)
    adv = F.binary_cross_entropy_with_logits(logit_g, torch.ones_like(logit_g))
    lam1 = cfg.lambda1 if cfg.model == "stc" else 0.0
    fake_pos = forward_kinematics(fake)
    st, st_c, st_s = st_loss(forward_kinematics(rot), fake_pos, w, mask, lam1, cfg.lambda2, cfg.phi_scale)
    loss_g = adv + st
    ms = fake.new_zeros(())
    ms_weight = settled(cfg.ms_weight, "ms_weight")
    if ms_weight > 0:  # diversity: two noises for one condition should give two clips
        z2 = sample_noise(B, T, gen, noise).to(device)
        fake2 = hold_last(g(codes, labels, z2), mask)
        dy = (fake_pos - forward_kinematics(fake2)).abs().mean()
        ms = F.relu(1.0 - dy / cfg.ms_target)
        loss_g = loss_g + ms_weight * ms
    opt_g.zero_grad(set_to_none=True)
    loss_g.backward()
    opt_g.step()
    opt_d.zero_grad(set_to_none=True)  # the G pass left gradients in D

    p = torch.sigmoid(logits.detach())
    return {
        "loss_d": loss_d.item(),
        "loss_d_real": l_real.item(),
        "loss_d_fake": l_fake.item(),
        "loss_d_neg": l_neg.item(),
        "loss_g": loss_g.item(),
        "loss_g_adv": adv.item(),
        "loss_g_ms": ms.item(),
        "loss_st": st.item(),
        "loss_st_cond": st_c.item(),
        "loss_st_smooth": st_s.item(),
        "d_real": p[:B].mean().item(),
        "d_fake": p[B : 2 * B].mean().item(),
        "d_neg": p[2 * B :].mean().item() if neg is not None else float("nan"),
    }


@torch.no_grad()
def evaluate(g, d, clips: mdata.ClipArrays, cfg: TrainConfig, device, seed: int = 12345) -> dict:
    """Val metrics: L_ST terms and D's mean scores on real vs generated val windows (first T
    frames, fixed noise), in eval mode; val_real_smooth is the smoothness term of the real
    windows themselves (how much real motion moves)."""
    if len(clips) == 0:
        return {}
    g_mod, d_mod = getattr(g, "module", g), getattr(d, "module", d)
    g_mod.eval(), d_mod.eval()
    ds = mdata.WindowDataset(clips, cfg.frames, random_windows=False)
    gen = torch.Generator().manual_seed(seed)
    sums: dict[str, float] = {}
    n = 0
    for batch in DataLoader(ds, batch_size=cfg.batch_size, shuffle=False):
        b = _batch_to(batch, device)
        B, T = b["rotations"].shape[:2]
        z = sample_noise(B, T, gen, settled(cfg.noise, "noise")).to(device)
        fake = hold_last(g_mod(b["codes"], b["label"], z), b["mask"])
        real_pos = forward_kinematics(b["rotations"])
        _, c, s = st_loss(real_pos, forward_kinematics(fake), b["weights"], b["mask"], 1.0, 1.0, cfg.phi_scale)
        _, _, s_real = st_loss(real_pos, real_pos, b["weights"], b["mask"], 0.0, 1.0, cfg.phi_scale)
        dr = torch.sigmoid(d_mod(b["rotations"], b["codes"], b["label"], b["mask"])).mean()
        df = torch.sigmoid(d_mod(fake, b["codes"], b["label"], b["mask"])).mean()
        for k, v in (
            ("val_st_cond", c),
            ("val_st_smooth", s),
            ("val_real_smooth", s_real),
            ("val_d_real", dr),
            ("val_d_fake", df),
        ):
            sums[k] = sums.get(k, 0.0) + float(v) * B
        n += B
    g_mod.train(), d_mod.train()
    return {k: v / n for k, v in sums.items()}


# ------------------------------------------------------------------------------------------- train
def train(
    shards: str | Path,
    run_dir: str | Path,
    model: str = "stc",
    epochs: int = 30,
    seed: int = 0,
    device: str = "cpu",
    batch_size: int = 32,
    resume: bool = False,
    **options,
) -> dict:
    """Train STC-GAN (`model="stc"`) or the C-GAN baseline (`"cgan"`) on the built data set
    `shards`; checkpoints, metrics.csv, val.csv and loss_curves.png go to `run_dir`.

    With `resume`, training continues from run_dir/last.pt up to `epochs` epochs in all (the
    architecture and schedule come from the checkpoint).  Returns a summary dict."""
    shards, run = Path(shards), Path(run_dir)
    cfg = TrainConfig(model=model, epochs=epochs, seed=seed, device=device, batch_size=batch_size, **options)
    ck = None
    if resume and (run / LAST).is_file():
        ck = load_checkpoint(run / LAST)
        saved = TrainConfig.from_dict(ck["config"])
        if saved.model != cfg.model:
            raise ValueError(f"{run}: checkpoint is a {saved.model!r} run, not {cfg.model!r}")
        # architecture, schedule and seeds come from the checkpoint; only the length and the
        # run-time settings may change
        cfg = TrainConfig.from_dict(
            {
                **asdict(saved),
                "epochs": epochs,
                "device": device,
                "progress": cfg.progress,
                "threads": cfg.threads,
                "max_steps_per_epoch": cfg.max_steps_per_epoch,
            }
        )
    elif not resume and (run / LAST).is_file():
        raise FileExistsError(f"{run}: already holds a run ({LAST}); resume it or choose another folder")
    torch.set_num_threads(max(1, cfg.threads))
    dist = init_distributed(cfg.device)
    dev = pick_device(cfg.device, dist)
    if dist.main:
        run.mkdir(parents=True, exist_ok=True)
    t_load = time.time()
    td = mdata.load_training_data(
        shards, cfg.model, ck["config"]["embedding"] if ck else cfg.embedding, cfg.main_joint_mix, cfg.label_field
    )
    if ck and ck["vocab"] != td.vocab:
        raise ValueError(f"{shards}: label vocabulary differs from the checkpoint's")
    if ck and float(ck.get("fps", 5.0)) != td.fps:
        raise ValueError(f"{shards}: built at {td.fps:g} fps, the checkpoint was trained at {ck.get('fps', 5.0):g} fps")
    cfg.embedding = td.embedding
    cfg.shards = str(shards.resolve())
    settle_config(cfg, td.pose_spread, td.label_spread)
    if dist.main and td.embedding and not (run / EMBEDDING_COPY).is_file():
        shutil.copyfile(td.embedding, run / EMBEDDING_COPY)  # generation needs no data set
    if dist.main:
        log.info(
            "%d train clips, %d val, %d negatives, %d labels, main joints: %s (%.1fs)",
            len(td.train),
            len(td.val),
            len(td.negatives),
            len(td.vocab),
            "ST-NBNN weights" if td.main_joints else "all joints equal",
            time.time() - t_load,
        )

    g: torch.nn.Module  # a Generator and a Discriminator, wrapped in DDP below when distributed
    d: torch.nn.Module
    g, d = build_networks(cfg, len(td.vocab))
    g.to(dev), d.to(dev)
    opt_g, opt_d, sched_g, sched_d = build_optimisers(cfg, g, d)
    gen = torch.Generator().manual_seed(cfg.seed * 7919 + dist.rank)
    start_epoch, step = 0, 0
    if ck:
        g.load_state_dict(ck["G"]), d.load_state_dict(ck["D"])
        opt_g.load_state_dict(ck["opt_g"]), opt_d.load_state_dict(ck["opt_d"])
        sched_g.load_state_dict(ck["sched_g"]), sched_d.load_state_dict(ck["sched_d"])
        start_epoch, step = int(ck["epoch"]), int(ck["step"])
        rng = ck["rng"]
        torch.set_rng_state(rng["torch"][dist.rank] if rng["torch"].dim() > 1 else rng["torch"])
        gen.set_state(rng["noise"][dist.rank] if rng["noise"].dim() > 1 else rng["noise"])
    else:
        torch.manual_seed(cfg.seed * 104729 + dist.rank)  # dropout stream, distinct per rank

    if dist.world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP

        ids = [dev.index] if dev.type == "cuda" else None
        g, d = DDP(g, device_ids=ids), DDP(d, device_ids=ids)
    train_ds = mdata.WindowDataset(td.train, cfg.frames, seed=cfg.seed)
    neg_ds = mdata.WindowDataset(td.negatives, cfg.frames, seed=cfg.seed + 1)
    sampler: DistributedSampler[int] = DistributedSampler(
        train_ds, num_replicas=dist.world, rank=dist.rank, shuffle=True, seed=cfg.seed
    )
    per_rank = math.ceil(len(train_ds) / dist.world)
    loader = DataLoader(
        train_ds, batch_size=cfg.batch_size, sampler=sampler, drop_last=per_rank >= cfg.batch_size
    )  # no 1-clip batch at an epoch's end
    metrics = MetricsLog(run, dist.main, step if ck else None, cfg.tensorboard)
    val_path = run / VAL_METRICS
    if dist.main and not ck:
        val_path.unlink(missing_ok=True)
    # training seconds so far (a resumed run adds to its checkpoint's)
    t0 = time.time() - (float(ck.get("seconds", 0.0)) if ck else 0.0)
    last: dict = {}
    try:
        for epoch in range(start_epoch, cfg.epochs):
            sampler.set_epoch(epoch)
            train_ds.set_epoch(epoch)
            neg_ds.set_epoch(epoch)
            g.train(), d.train()
            batches = loader
            if cfg.progress and dist.main:
                from tqdm import tqdm

                batches = tqdm(loader, desc=f"{cfg.model} epoch {epoch + 1}/{cfg.epochs}", unit="step", leave=False)
            for i, batch in enumerate(batches):
                if cfg.max_steps_per_epoch and i >= cfg.max_steps_per_epoch:
                    break
                b = _batch_to(batch, dev)
                neg = _negative_batch(neg_ds, cfg.neg_batch, gen, dev)
                m = train_step(b, neg, g, d, opt_g, opt_d, cfg, gen)
                step += 1
                last = {
                    "step": step,
                    "epoch": epoch + 1,
                    **m,
                    "lr_g": opt_g.param_groups[0]["lr"],
                    "lr_d": opt_d.param_groups[0]["lr"],
                    "seconds": round(time.time() - t0, 3),
                }
                metrics.write(last)
                if cfg.progress and dist.main and hasattr(batches, "set_postfix"):
                    batches.set_postfix(d=f"{m['loss_d']:.3f}", g=f"{m['loss_g_adv']:.3f}", st=f"{m['loss_st']:.4f}")
            sched_g.step()
            sched_d.step()
            if dist.main:
                val = evaluate(g, d, td.val, cfg, dev)
                _append_val(val_path, {"epoch": epoch + 1, "step": step, **val})
                _checkpoint(
                    run, epoch + 1, step, cfg, td, g, d, opt_g, opt_d, sched_g, sched_d, gen, dist, time.time() - t0
                )
            elif dist.world > 1:
                _checkpoint(
                    run, epoch + 1, step, cfg, td, g, d, opt_g, opt_d, sched_g, sched_d, gen, dist, time.time() - t0
                )
    finally:
        metrics.close()
    summary = {
        "model": cfg.model,
        "epochs": cfg.epochs,
        "steps": step,
        "seconds": round(time.time() - t0, 2),
        "train_clips": len(td.train),
        "negatives": len(td.negatives),
        "labels": len(td.vocab),
        "main_joints": td.main_joints,
        "fps": td.fps,
        "last": last,
    }
    if start_epoch >= cfg.epochs and (run / "summary.json").is_file():
        return json.loads((run / "summary.json").read_text())  # nothing left to train: keep the record
    if dist.main:
        if (run / METRICS).is_file():
            plot_curves(run)
        (run / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _append_val(path: Path, row: dict) -> None:
    new = not path.is_file()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, list(row))
        if new:
            w.writeheader()
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def _checkpoint(
    run: Path,
    epoch: int,
    step: int,
    cfg: TrainConfig,
    td: mdata.TrainingData,
    g,
    d,
    opt_g,
    opt_d,
    sched_g,
    sched_d,
    gen: torch.Generator,
    dist: Dist,
    seconds: float = 0.0,
) -> None:
    """Every epoch: RUN/checkpoints/epoch_NNNN.pt and RUN/last.pt.  RNG states of every rank are
    gathered (stacked as tensors) so a DDP run resumes exactly too."""
    torch_rng, noise_rng = torch.get_rng_state(), gen.get_state()
    if dist.world > 1:
        import torch.distributed as tdist

        gathered_t = [torch.empty_like(torch_rng) for _ in range(dist.world)]
        gathered_n = [torch.empty_like(noise_rng) for _ in range(dist.world)]
        tdist.all_gather_object(gathered_t, torch_rng)
        tdist.all_gather_object(gathered_n, noise_rng)
        torch_rng, noise_rng = torch.stack(gathered_t), torch.stack(gathered_n)
        if not dist.main:
            return
    state = {
        "format": CHECKPOINT_FORMAT,
        "epoch": epoch,
        "step": step,
        "config": _plain(asdict(cfg)),
        "vocab": list(td.vocab),
        "main_joints": bool(td.main_joints),
        "fps": float(td.fps),
        "G": getattr(g, "module", g).state_dict(),
        "D": getattr(d, "module", d).state_dict(),
        "opt_g": opt_g.state_dict(),
        "opt_d": opt_d.state_dict(),
        "sched_g": sched_g.state_dict(),
        "sched_d": sched_d.state_dict(),
        "rng": {"torch": torch_rng, "noise": noise_rng},
        "seconds": float(seconds),
    }
    save_checkpoint(run / "checkpoints" / f"epoch_{epoch:04d}.pt", state)
    save_checkpoint(run / LAST, state)


# ------------------------------------------------------------------------------------------- plots
def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    if len(x) < k or k <= 1:
        return x
    c = np.cumsum(np.insert(x, 0, 0.0))
    head = c[1:k] / np.arange(1, k)
    return np.concatenate([head, (c[k:] - c[:-k]) / k])


def plot_curves(run: str | Path) -> Path:
    """RUN/loss_curves.png: G's adversarial loss against L_ST (the paper's training figure), and
    D's loss with its mean scores on real, fake and negative clips."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = Path(run)
    with open(run / METRICS, newline="") as f:
        rows = list(csv.DictReader(f))
    col = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
    steps = col("step")
    k = max(1, len(rows) // 50)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.plot(steps, _smooth(col("loss_g_adv"), k), label="generator (adversarial)")
    if (col("loss_st") != 0).any():  # the C-GAN has no reference, so no L_ST
        a.plot(steps, _smooth(col("loss_st"), k), label="spatiotemporal $L_{ST}$")
    if rows and rows[0].get("loss_g_ms") not in (None, ""):  # runs from before the term lack it
        ms = col("loss_g_ms")
        if (ms > 0).any():
            a.plot(steps, _smooth(ms, k), label="diversity (hinge)")
    a.set_xlabel("step"), a.set_ylabel("loss"), a.set_title("Generator"), a.legend()
    b.plot(steps, _smooth(col("loss_d"), k), label="discriminator loss")
    for name in ("d_real", "d_fake", "d_neg"):
        v = col(name)
        if np.isfinite(v).any():
            b.plot(steps, _smooth(np.nan_to_num(v), k), label=f"D({name[2:]})", alpha=0.8)
    b.set_xlabel("step"), b.set_title("Discriminator"), b.legend()
    fig.suptitle(f"{run.name}: smoothed over {k} steps")
    fig.tight_layout()
    out = run / CURVES
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# ----------------------------------------------------------------------------------- lambda sweep
def choose_lambdas(
    shards: str | Path, work_dir: str | Path, grid1=(0.25, 0.5, 1.0), grid2=(0.0, 0.25), epochs: int = 10, **options
) -> dict:
    """Small cross-validation of (lambda1, lambda2) for STC-GAN: train each pair briefly and score
    it on the val split: score = val_st_cond - log val_d_fake + |log(val_st_smooth /
    val_real_smooth)|, i.e. close to the reference, judged realistic by D, and moving as much as
    real motion does (without the last term a large lambda2 wins by freezing the clips: the
    smoothness term of a still pose is 0).  Runs resume, so
    an interrupted sweep continues.  Returns the scores and the best pair (also written to
    WORK/lambdas.json)."""
    work = Path(work_dir)
    scores = []
    for l1 in grid1:
        for l2 in grid2:
            run = work / f"l1_{l1:g}_l2_{l2:g}"
            train(shards, run, "stc", epochs=epochs, lambda1=l1, lambda2=l2, resume=True, **options)
            with open(run / VAL_METRICS, newline="") as f:
                last = list(csv.DictReader(f))[-1]
            score = (
                float(last["val_st_cond"])
                - math.log(max(float(last["val_d_fake"]), 1e-6))
                + abs(math.log(max(float(last["val_st_smooth"]), 1e-9) / max(float(last["val_real_smooth"]), 1e-9)))
            )
            scores.append({"lambda1": l1, "lambda2": l2, "score": score, **{k: float(v) for k, v in last.items()}})
    best = min(scores, key=lambda s: s["score"])
    result = {"scores": scores, "best": {"lambda1": best["lambda1"], "lambda2": best["lambda2"]}}
    work.mkdir(parents=True, exist_ok=True)
    (work / "lambdas.json").write_text(json.dumps(result, indent=2))
    return result


def choose_lambdas_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="animgan choose-lambdas", description=choose_lambdas.__doc__)
    p.add_argument("shards", help="built data set folder")
    p.add_argument("-o", "--work", required=True, help="folder for the sweep's runs and lambdas.json")
    p.add_argument("--lambda1", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    p.add_argument("--lambda2", type=float, nargs="+", default=[0.0, 0.25])
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    res = choose_lambdas(
        a.shards, a.work, tuple(a.lambda1), tuple(a.lambda2), epochs=a.epochs, seed=a.seed, progress=False
    )
    for s in res["scores"]:
        print(
            f"lambda1 {s['lambda1']:<5g} lambda2 {s['lambda2']:<5g} score {s['score']:8.4f}  "
            f"val_cond {s['val_st_cond']:.4f}  val_smooth {s['val_st_smooth']:.4f}  D(fake) {s['val_d_fake']:.3f}"
        )
    print(json.dumps(res["best"]))
    return 0


# --------------------------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="animgan train", description="Train STC-GAN or the C-GAN baseline.")
    p.add_argument("shards", help="built data set folder (animgan build -o OUT)")
    p.add_argument("-o", "--run", required=True, help="run folder for checkpoints and metrics")
    p.add_argument("--model", choices=("stc", "cgan"), default="stc")
    d = TrainConfig()
    p.add_argument(
        "--label-field",
        choices=mdata.LABEL_FIELDS,
        default=d.label_field,
        help="column the C-GAN is conditioned on: label (content/action) or style",
    )
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument(
        "--frames",
        type=int,
        default=d.frames,
        help="training window length in frames of the data set's rate (32 = 6.4 s at 5 fps)",
    )
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--device", default=d.device, help="cpu (default) or cuda")
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument("--lambda1", type=float, default=d.lambda1)
    p.add_argument("--lambda2", type=float, default=d.lambda2)
    p.add_argument("--g-lr", type=float, default=d.g_lr)
    p.add_argument("--g-beta1", type=float, default=d.g_beta1)
    p.add_argument("--d-lr", type=float, default=d.d_lr)
    p.add_argument("--d-momentum", type=float, default=d.d_momentum)
    p.add_argument(
        "--d-optim",
        choices=("sgd", "adam"),
        default=None,
        help="discriminator optimiser (default: sgd for stc, adam for cgan)",
    )
    p.add_argument(
        "--d-cond",
        choices=D_COND_MODES,
        default=None,
        help="how D takes its condition (default: concat for stc, projection for cgan)",
    )
    p.add_argument(
        "--ms-weight", type=float, default=None, help="diversity term weight (default: 0 for stc, 1 for cgan)"
    )
    p.add_argument("--g-hidden", type=int, default=d.g_hidden)
    p.add_argument("--d-channels", type=int, default=d.d_channels)
    p.add_argument("--dropout", type=float, default=d.dropout, help="generator dropout")
    p.add_argument("--d-dropout", type=float, default=d.d_dropout, help="discriminator dropout")
    p.add_argument(
        "--noise",
        choices=NOISE_MODES,
        default=None,
        help="noise over a clip's frames: smooth AR(1) path (default), one draw, or iid per frame",
    )
    p.add_argument("--max-steps-per-epoch", type=int, default=0)
    p.add_argument("--embedding", default=None, help="pose embedding ONNX (default OUT/embedding/...)")
    p.add_argument("--resume", action="store_true", help="continue RUN/last.pt up to --epochs")
    p.add_argument("--no-progress", action="store_true")
    return p


def train_main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    summary = train(
        a.shards,
        a.run,
        a.model,
        epochs=a.epochs,
        seed=a.seed,
        device=a.device,
        batch_size=a.batch_size,
        resume=a.resume,
        frames=a.frames,
        threads=a.threads,
        label_field=a.label_field,
        noise=a.noise,
        lambda1=a.lambda1,
        lambda2=a.lambda2,
        g_lr=a.g_lr,
        g_beta1=a.g_beta1,
        d_lr=a.d_lr,
        d_momentum=a.d_momentum,
        d_optim=a.d_optim,
        d_cond=a.d_cond,
        ms_weight=a.ms_weight,
        g_hidden=a.g_hidden,
        d_channels=a.d_channels,
        dropout=a.dropout,
        d_dropout=a.d_dropout,
        max_steps_per_epoch=a.max_steps_per_epoch,
        embedding=a.embedding,
        progress=not a.no_progress,
    )
    close_distributed()
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(train_main())
