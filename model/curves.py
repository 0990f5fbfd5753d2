"""RUN/loss_curves.png from RUN/metrics.csv: the paper's training figure."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from animgan.model.checkpoint import CURVES, METRICS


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
