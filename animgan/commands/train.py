"""`animgan train`: its options, built from `TrainConfig`'s fields (`CLI_OPTIONS`), and the run:
train, close the process group, print the summary (rank 0).  Under torchrun:
`torchrun --nproc_per_node N -m animgan train ...`."""

from __future__ import annotations

import argparse
import logging
import os
from dataclasses import fields
from pathlib import Path

from animgan.commands import existing_folder
from animgan.model.config import (
    COND_FORMS,
    D_COND_MODES,
    G_INPUTS,
    LABEL_FIELDS,
    MS_FORMS,
    NOISE_MODES,
    TrainConfig,
)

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
    "ms_weight": "diversity term weight (default: 2 for stc, 1 for cgan)",
    "ms_target": "m: the sample spread the diversity term pushes to (default: 0.10 for stc, the same-label spread for cgan)",
    "ms_form": "stc: one diversity hinge over all joints (default) or one per body part",
    "cond_form": "L_ST holds each sample to the reference, or the mean of two samples (an offset only)",
    "root_m": "stc: metres per axis G may move the reference's root track by (default 0: keeps it)",
    "main_joint_mix": "share of equal joint weights blended into the ST-NBNN weights of L_ST",
    "foot_weight": "foot-contact term weight (default: 10 for stc, 0 for cgan)",
    "aux_weight": "AC-GAN term: D also names each clip's label, and G's sample must carry its reference's (default: 1 for stc, 0 for cgan)",
    "g_input": "what G reads: the reference's rotations and pose codes (default for stc) or pose codes only",
    "g_hidden": "",
    "d_channels": "",
    "dropout": "generator dropout (default: 0.5 for stc, 0 for cgan)",
    "d_dropout": "discriminator dropout",
    "noise": "noise over a clip's frames: smooth AR(1) path (cgan default), one draw (stc default), or iid per frame",
    "max_steps_per_epoch": "0: the whole epoch",
    "embedding": "pose embedding ONNX (default OUT/embedding/...)",
}
CLI_CHOICES = {
    "label_field": LABEL_FIELDS,
    "d_optim": ("sgd", "adam"),
    "d_cond": D_COND_MODES,
    "noise": NOISE_MODES,
    "g_input": G_INPUTS,
    "ms_form": MS_FORMS,
    "cond_form": COND_FORMS,
}
_TYPES = {"int": int, "float": float, "str": str}


def add_arguments(p: argparse.ArgumentParser) -> None:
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


def run(a: argparse.Namespace) -> int:
    from animgan.model.distributed import close_distributed
    from animgan.model.train import train

    existing_folder(a.shards, "data set folder")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    options = {name: getattr(a, name) for name in CLI_OPTIONS}
    summary = train(a.shards, a.run, a.model, resume=a.resume, progress=not a.no_progress, **options)
    close_distributed()
    if int(os.environ.get("RANK", "0")) == 0:
        print("\n".join(summary_lines(summary, Path(a.run))))
    return 0


# The losses worth a glance at the end, in the order the progress bar shows them.
SUMMARY_LOSSES = ("loss_d", "loss_g_adv", "loss_st")


def summary_lines(summary: dict, run: Path) -> list[str]:
    """A few lines for a person; every number is in RUN/summary.json, which train() wrote."""
    lines = [
        f"trained {summary.get('model')}: {summary.get('epochs')} epoch(s), {summary.get('steps')} step(s) "
        f"in {summary.get('seconds')} s on {summary.get('train_clips')} clip(s) "
        f"({summary.get('negatives')} negative(s), {summary.get('labels')} label(s))"
    ]
    last = summary.get("last") or {}
    losses = [f"{k} {last[k]:.4g}" for k in SUMMARY_LOSSES if isinstance(last.get(k), (int, float))]
    if losses:
        lines.append(f"last step (epoch {last.get('epoch')}): " + ", ".join(losses))
    lines.append(f"run: {run} (summary.json, metrics.csv, val.csv, loss_curves.png, last.pt)")
    return lines
