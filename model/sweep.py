"""Choosing STC-GAN's lambda1/lambda2 on the val split: short runs over a grid
(`animgan choose-lambdas`)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from animgan.core.files import atomic_write_text
from animgan.model.checkpoint import VAL_METRICS
from animgan.model.train import train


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
    atomic_write_text(work / "lambdas.json", json.dumps(result, indent=2))
    return result
