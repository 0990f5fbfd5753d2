"""`animgan evaluate`: score an STC-GAN run (and a C-GAN run) against references with
`animgan.model.evaluate`, print the summary's means (the report goes to OUT)."""

from __future__ import annotations

import argparse
import json

from animgan.commands import UsageError
from animgan.model.data import LABEL_FIELDS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="STC-GAN run folder")
    p.add_argument("--shards", required=True, help="built data set folder the runs were trained on")
    p.add_argument(
        "--references",
        default=None,
        metavar="OTHER_BUILD",
        help="take the references from this separate build (takes the runs never saw; labels "
        "matched by name) instead of the test split of --shards",
    )
    p.add_argument("--cgan-run", help="C-GAN run folder to compare against")
    p.add_argument("-o", "--out", required=True, help="report folder")
    p.add_argument("--n-refs", type=int, default=50)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise-sigma", type=float, default=0.1)
    p.add_argument(
        "--label-field",
        choices=LABEL_FIELDS,
        default=None,
        help="labels to score against (default: the C-GAN run's, else label)",
    )
    p.add_argument(
        "--no-foot-cleanup",
        action="store_true",
        help="score the generators' raw feet (default: planted, as animgan generate writes them)",
    )


def run(a: argparse.Namespace) -> int:
    from animgan.model.evaluate import evaluate

    try:
        res = evaluate(
            a.run,
            a.cgan_run,
            a.shards,
            a.out,
            n_refs=a.n_refs,
            seed=a.seed,
            repeats=a.repeats,
            noise_sigma=a.noise_sigma,
            label_field=a.label_field,
            foot_cleanup=not a.no_foot_cleanup,
            references=a.references,
        )
    except (ValueError, FileNotFoundError) as e:
        raise UsageError(f"evaluate: {e}") from None
    print(json.dumps({n: {k: v["mean"] for k, v in m.items()} for n, m in res["summary"].items()}, indent=2))
    return 0
