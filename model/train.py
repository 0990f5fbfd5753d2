"""STC-GAN training (paper, Problem Formulation, Spatiotemporal Conditioning, Implementation
Details) and the C-GAN baseline (`model="cgan"`: same networks, conditioned on the action label):
the loop over epochs (`train`), the val metrics of every epoch and the checkpoints.

Elsewhere: the step and its losses (D: BCE with logits, noisy labels, hard negatives; G: the
non-saturating adversarial term plus L_ST; the C-GAN's diversity term) in `model.steps`
(`train_step`); ranks and devices in `model.distributed`; `animgan train`'s options in
`animgan.commands.train`.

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

import csv
import json
import logging
import math
import shutil
import time
from dataclasses import asdict
from pathlib import Path

import torch
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from animgan.core.files import atomic_write_text
from animgan.model import data as mdata
from animgan.model.checkpoint import (
    CHECKPOINT_FORMAT,
    EMBEDDING_COPY,
    LAST,
    METRICS,
    VAL_METRICS,
    load_checkpoint,
    plain,
    run_embedding,
    save_checkpoint,
)
from animgan.model.config import TrainConfig, settle_config
from animgan.model.curves import plot_curves
from animgan.model.distributed import Dist, init_distributed, pick_device
from animgan.model.steps import (
    MetricsLog,
    batch_to,
    build_networks,
    build_optimisers,
    evaluate,
    negative_batch,
    train_step,
)

log = logging.getLogger("animgan.train")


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
        shards,
        cfg.model,
        run_embedding(run, ck["config"]["embedding"]) if ck else cfg.embedding,
        cfg.main_joint_mix,
        cfg.label_field,
    )
    if ck and ck["vocab"] != td.vocab:
        why = (
            f" (it has {mdata.NO_LABEL!r} as a class, as runs trained before 2026-12-24 did: train a new run)"
            if mdata.NO_LABEL in ck["vocab"]
            else ""
        )
        raise ValueError(f"{shards}: label vocabulary differs from the checkpoint's{why}")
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
                b = batch_to(batch, dev)
                neg = negative_batch(neg_ds, cfg.neg_batch, gen, dev)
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
        atomic_write_text(run / "summary.json", json.dumps(summary, indent=2))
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
