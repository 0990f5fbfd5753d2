"""`animgan sample`: write the bundled sample corpus (every format animgan reads)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--out", required=True)
    p.add_argument("--seed", type=int, default=0)


def run(a: argparse.Namespace) -> int:
    from animgan.pipeline.sample_corpus import write_corpus

    files = write_corpus(Path(a.out), seed=a.seed)
    print(f"wrote {len(files)} sample files to {a.out}")
    return 0
