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

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from animgan.model import data as mdata
from animgan.model.checkpoint import (
    CHECKPOINT_FORMAT,
    EMBEDDING_COPY,
    LAST,
    METRICS,
    VAL_METRICS,
    load_checkpoint,
    plain,
    save_checkpoint,
)
from animgan.model.config import TrainConfig, require_settled, settle_config, settled
from animgan.model.curves import plot_curves
from animgan.model.fk import forward_kinematics
from animgan.model.losses import d_targets, hold_last, st_loss
from animgan.model.networks import D_COND_MODES, NOISE_MODES, Discriminator, Generator, sample_noise

log = logging.getLogger("animgan.train")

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


# ------------------------------------------------------------------------------------------ losses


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


def build_networks(cfg: TrainConfig, n_labels: int) -> tuple[Generator, Discriminator]:
    require_settled(cfg)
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
        "config": plain(asdict(cfg)),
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


# ----------------------------------------------------------------------------------- lambda sweep


# --------------------------------------------------------------------------------------------- CLI
# The TrainConfig fields `animgan train` takes as options (--field-name), with their help; type
# and default come from the dataclass, so the two cannot drift apart.
CLI_OPTIONS = {
    "label_field": "column the C-GAN is conditioned on: label (content/action) or style",
    "epochs": "",
    "batch_size": "",
    "frames": "training window length in frames of the data set's rate (32 = 6.4 s at 5 fps)",
    "seed": "",
    "device": "cpu (default) or cuda",
    "threads": "",
    "lambda1": "",
    "lambda2": "",
    "g_lr": "",
    "g_beta1": "",
    "d_lr": "discriminator learning rate (default: 0.01 for stc, 2e-4 for cgan)",
    "d_momentum": "",
    "d_optim": "discriminator optimiser (default: sgd for stc, adam for cgan)",
    "d_cond": "how D takes its condition (default: concat for stc, projection for cgan)",
    "ms_weight": "diversity term weight (default: 0 for stc, 1 for cgan)",
    "g_hidden": "",
    "d_channels": "",
    "dropout": "generator dropout (default: 0.5 for stc, 0 for cgan)",
    "d_dropout": "discriminator dropout",
    "noise": "noise over a clip's frames: smooth AR(1) path (default), one draw, or iid per frame",
    "max_steps_per_epoch": "0: the whole epoch",
    "embedding": "pose embedding ONNX (default OUT/embedding/...)",
}
CLI_CHOICES = {
    "label_field": mdata.LABEL_FIELDS,
    "d_optim": ("sgd", "adam"),
    "d_cond": D_COND_MODES,
    "noise": NOISE_MODES,
}
_TYPES = {"int": int, "float": float, "str": str}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="animgan train", description="Train STC-GAN or the C-GAN baseline.")
    p.add_argument("shards", help="built data set folder (animgan build -o OUT)")
    p.add_argument("-o", "--run", required=True, help="run folder for checkpoints and metrics")
    p.add_argument("--model", choices=("stc", "cgan"), default="stc")
    defaults = TrainConfig()
    for f in fields(TrainConfig):
        if f.name not in CLI_OPTIONS:
            continue
        kind = _TYPES[str(f.type).split("|")[0].strip()]  # "float | None" -> float
        p.add_argument(
            f"--{f.name.replace('_', '-')}",
            type=kind,
            default=getattr(defaults, f.name),
            choices=CLI_CHOICES.get(f.name),
            help=CLI_OPTIONS[f.name] or None,
        )
    p.add_argument("--resume", action="store_true", help="continue RUN/last.pt up to --epochs")
    p.add_argument("--no-progress", action="store_true")
    return p


def train_main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    options = {name: getattr(a, name) for name in CLI_OPTIONS}
    summary = train(a.shards, a.run, a.model, resume=a.resume, progress=not a.no_progress, **options)
    close_distributed()
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(train_main())
