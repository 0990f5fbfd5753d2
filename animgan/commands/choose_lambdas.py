"""`animgan choose-lambdas`: choose STC-GAN's lambda1/lambda2 on the val split (short runs over a grid)."""

from __future__ import annotations

import argparse
import json
import logging


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("shards", help="built data set folder")
    p.add_argument("-o", "--work", required=True, help="folder for the sweep's runs and lambdas.json")
    p.add_argument("--lambda1", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    p.add_argument("--lambda2", type=float, nargs="+", default=[0.0, 0.25])
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)


def run(a: argparse.Namespace) -> int:
    from animgan.model.sweep import choose_lambdas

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
