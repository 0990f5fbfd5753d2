"""One training step of STC-GAN or the C-GAN and what it needs: networks and optimisers built from
the settled config, batches on the device, the D then G update (`train_step`), the val metrics
(`evaluate`) and the per-step metrics log (RUN/metrics.csv).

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
* A diversity term, ms_weight * relu(1 - |G(z1) - G(z2)| / ms_target) for two noise draws with
  one condition: the hinge form of mode seeking (Mao et al. 2019, "MSGAN"; DSGAN's clamp, Yang et
  al. 2019); it stops pushing once the samples are as far apart as the target.  C-GAN: |.| the
  mean absolute difference of hips-relative joint positions, ms_target the train split's
  same-label spread (`data.label_spread`).  STC-GAN with g_input "reference": |.| the mean joint
  distance in metres (as model/novelty.py's sample_spread), over all joints or per body part
  (`reference_diversity`), ms_target REFERENCE_SPREAD_M.
* AC-GAN (Odena et al. 2017), with an aux weight: D also names each real clip's label from its
  motion features (cross-entropy, unlabelled clips left out), and G's sample must be named with
  its condition's label.  It asks G's variation to keep what makes the reference a walk.
* STC-GAN with a foot weight: where the reference's foot is planted, G's stays where the
  reference's is (`losses.foot_loss`; with `root_m`, compared in the world).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from animgan.core.files import atomic_open
from animgan.model import data as mdata
from animgan.model.checkpoint import METRICS
from animgan.model.config import TrainConfig, require_settled, settled
from animgan.model.fk import forward_kinematics
from animgan.model.losses import d_targets, foot_loss, hold_last, st_loss
from animgan.model.networks import Discriminator, Generator, sample_noise, split_output
from animgan.model.novelty import PARTS

METRIC_FIELDS = [
    "step",
    "epoch",
    "loss_d",
    "loss_d_real",
    "loss_d_fake",
    "loss_d_neg",
    "loss_d_cls",
    "loss_g",
    "loss_g_adv",
    "loss_g_ms",
    "loss_g_foot",
    "loss_g_cls",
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


def build_networks(cfg: TrainConfig, n_labels: int) -> tuple[Generator, Discriminator]:
    require_settled(cfg)
    torch.manual_seed(cfg.seed)
    g = make_generator(cfg, n_labels)
    d = Discriminator(
        cfg.model,
        n_labels,
        channels=cfg.d_channels,
        dropout=cfg.d_dropout,
        kt=cfg.kt,
        cond_mode=settled(cfg.d_cond, "d_cond"),
        aux_classes=n_labels if settled(cfg.aux_weight, "aux_weight") > 0 else 0,
    )
    return g, d


def make_generator(cfg: TrainConfig, n_labels: int) -> Generator:
    """G as the (settled) config describes it: the one place its settings become arguments."""
    return Generator(
        cfg.model,
        n_labels,
        hidden=cfg.g_hidden,
        dropout=settled(cfg.dropout, "dropout"),
        skip=cfg.g_skip,
        reference=settled(cfg.g_input, "g_input") == "reference",
        root_m=cfg.root_m,
    )


def build_optimisers(cfg: TrainConfig, g: torch.nn.Module, d: torch.nn.Module):
    require_settled(cfg)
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
            with atomic_open(self.path, "w") as f:  # a kill while rewriting keeps the old log
                w = csv.DictWriter(f, METRIC_FIELDS)
                w.writeheader()
                w.writerows(rows)
        else:
            with atomic_open(self.path, "w") as f:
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


def batch_to(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device) for k, v in batch.items()}


def negative_batch(ds: mdata.WindowDataset, n: int, gen: torch.Generator, device) -> dict | None:
    if len(ds) == 0 or n <= 0:
        return None
    idx = torch.randint(len(ds), (n,), generator=gen).tolist()
    items = [ds[i] for i in idx]
    return {k: torch.as_tensor(np.stack([it[k] for it in items])).to(device) for k in items[0]}


_PARTS = tuple(list(j) for j in PARTS.values())


def reference_diversity(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor, target: float, form: str) -> torch.Tensor:
    """STC-GAN's diversity hinge for two samples a, b (B, T, 21, 3) of one reference: the mean
    joint distance over valid frames (as model/novelty.py's sample_spread) pushed up to `target`
    m; "parts": one hinge per body part (novelty.PARTS: hands, arms, legs, spine), averaged, so
    swinging the hands - the cheapest way to a large mean - cannot stand in for the rest."""
    m = mask[..., None]
    d = (a - b).norm(dim=-1) * m  # (B, T, 21)
    if form == "joints":
        return F.relu(1.0 - d.sum() / (m.sum() * d.shape[-1]).clamp_min(1.0) / target)
    per = [d[..., j].sum() / (m.sum() * len(j)).clamp_min(1.0) for j in _PARTS]
    return torch.stack([F.relu(1.0 - x / target) for x in per]).mean()


def class_loss(class_logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy over the labelled clips (a clip without a label has index
    mdata.IGNORE_INDEX); 0 when none is labelled, not NaN."""
    if bool((labels != mdata.IGNORE_INDEX).any()):
        return F.cross_entropy(class_logits, labels, ignore_index=mdata.IGNORE_INDEX)
    return class_logits.sum() * 0.0


def train_step(batch: dict, neg: dict | None, g, d, opt_g, opt_d, cfg: TrainConfig, gen: torch.Generator) -> dict:
    """One D update then one G update; returns the step's metrics (floats)."""
    rot, codes, labels, mask, w = batch["rotations"], batch["codes"], batch["label"], batch["mask"], batch["weights"]
    B, T = rot.shape[:2]
    device = rot.device
    noise = settled(cfg.noise, "noise")
    z = sample_noise(B, T, gen, noise).to(device)
    fake, offset = split_output(g(codes, labels, z, rot))
    fake = hold_last(fake, mask)
    offset = hold_last(offset, mask) if offset is not None else None

    # --- D: one call on [real | fake | negatives] (DDP needs one forward per backward)
    parts = [(rot, codes, labels, mask), (fake.detach(), codes, labels, mask)]
    if neg is not None:
        parts.append((neg["rotations"], neg["codes"], neg["label"], neg["mask"]))
    cat = [torch.cat(x) for x in zip(*parts)]
    aux_weight = settled(cfg.aux_weight, "aux_weight")
    aux = aux_weight > 0
    l_cls = rot.new_zeros(())
    if aux:  # D learns to name the label of the real clips only (fakes and negatives carry none to learn)
        logits, cls = d(*cat, classes=True)
        l_cls = class_loss(cls[:B], labels)
    else:
        logits = d(*cat)
    t_real, t_fake = d_targets(B, B, cfg, gen, device)
    l_real = F.binary_cross_entropy_with_logits(logits[:B], t_real)
    l_fake = F.binary_cross_entropy_with_logits(logits[B : 2 * B], t_fake)
    l_neg = (
        F.binary_cross_entropy_with_logits(logits[2 * B :], torch.zeros_like(logits[2 * B :]))
        if neg is not None
        else logits.new_zeros(())
    )
    loss_d = l_real + l_fake + cfg.neg_weight * l_neg + aux_weight * l_cls
    opt_d.zero_grad(set_to_none=True)
    loss_d.backward()
    opt_d.step()

    # --- G: fool the updated D, plus the spatiotemporal term
    g_cls = fake.new_zeros(())
    if aux:  # G's sample must be named with its condition's label by D's head
        logit_g, cls_g = d(fake, codes, labels, mask, classes=True)
        g_cls = class_loss(cls_g, labels)
    else:
        logit_g = d(fake, codes, labels, mask)
    adv = F.binary_cross_entropy_with_logits(logit_g, torch.ones_like(logit_g))
    lam1 = cfg.lambda1 if cfg.model == "stc" else 0.0
    fake_pos = forward_kinematics(fake)
    real_pos = forward_kinematics(rot)
    ms = fake.new_zeros(())
    ms_weight = settled(cfg.ms_weight, "ms_weight")
    fake2_pos = None
    if ms_weight > 0:  # diversity: two noises for one condition should give two clips
        z2 = sample_noise(B, T, gen, noise).to(device)
        fake2_pos = forward_kinematics(hold_last(split_output(g(codes, labels, z2, rot))[0], mask))
        if cfg.g_input == "reference":
            ms = reference_diversity(fake_pos, fake2_pos, mask, cfg.ms_target, cfg.ms_form)
        else:
            ms = F.relu(1.0 - (fake_pos - fake2_pos).abs().mean() / cfg.ms_target)
    # "mean": L_ST's conditioning term holds the two samples' mean to the reference, so it
    # penalises an offset every sample shares and leaves their spread to the diversity term
    follow = 0.5 * (fake_pos + fake2_pos) if cfg.cond_form == "mean" and fake2_pos is not None else fake_pos
    st, st_c, st_s = st_loss(real_pos, fake_pos, w, mask, lam1, cfg.lambda2, cfg.phi_scale, follow=follow)
    loss_g = adv + st + ms_weight * ms + aux_weight * g_cls
    foot = fake.new_zeros(())
    foot_weight = settled(cfg.foot_weight, "foot_weight")
    if foot_weight > 0:
        foot = foot_loss(real_pos, fake_pos, batch["root"], mask, cfg.phi_scale, offset)
        loss_g = loss_g + foot_weight * foot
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
        "loss_d_cls": l_cls.item(),
        "loss_g": loss_g.item(),
        "loss_g_adv": adv.item(),
        "loss_g_ms": ms.item(),
        "loss_g_foot": foot.item(),
        "loss_g_cls": g_cls.item(),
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
        b = batch_to(batch, device)
        B, T = b["rotations"].shape[:2]
        z = sample_noise(B, T, gen, settled(cfg.noise, "noise")).to(device)
        fake = hold_last(split_output(g_mod(b["codes"], b["label"], z, b["rotations"]))[0], b["mask"])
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
