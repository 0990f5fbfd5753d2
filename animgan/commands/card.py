"""`animgan card`: write the data set card (Markdown + plots) into OUT/card/."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out")


def run(a: argparse.Namespace) -> int:
    from animgan.pipeline import outlock
    from animgan.pipeline.card import write_card

    with outlock.hold(Path(a.out)):  # the card is written into OUT: not while a build changes it
        print(write_card(Path(a.out)))
    return 0
