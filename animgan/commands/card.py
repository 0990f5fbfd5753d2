"""`animgan card`: write the data set card (Markdown + plots) into OUT/card/."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out")


def run(a: argparse.Namespace) -> int:
    from animgan.pipeline.card import write_card

    # into a new generation of OUT, under OUT's lock: never while a build changes it
    print(write_card(Path(a.out)))
    return 0
