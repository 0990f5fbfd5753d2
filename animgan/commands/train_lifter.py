"""`animgan train-lifter`: train the 2D -> 3D keypoint lifter (ONNX) on the clips of built data sets."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict


def add_arguments(p: argparse.ArgumentParser) -> None:
    from animgan.pipeline.lifting import LifterConfig

    p.add_argument("shards", nargs="+", help="output folders of `animgan build`")
    p.add_argument("-o", "--out", required=True, help="the ONNX file to write (a .json report goes beside it)")
    p.add_argument("--epochs", type=int, default=LifterConfig.epochs)
    p.add_argument("--seed", type=int, default=0)


def run(a: argparse.Namespace) -> int:
    from animgan.pipeline.lifting import train_lifter

    report = train_lifter(a.shards, a.out, epochs=a.epochs, seed=a.seed, progress=True)
    print(json.dumps(asdict(report), indent=2))
    return 0
