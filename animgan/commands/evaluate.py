"""`animgan evaluate`: score an STC-GAN run (and a C-GAN run) against references with
`animgan.model.evaluate`, print the verdict and the key means (the report and every number go
to OUT: report.md, results.json)."""

from __future__ import annotations

import argparse
from pathlib import Path

from animgan.commands import UsageError, existing_folder
from animgan.model.config import LABEL_FIELDS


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

    for folder, what in ((a.run, "run folder"), (a.cgan_run, "run folder"), (a.shards, "data set folder")):
        if folder is not None:
            existing_folder(folder, what)
    if a.references is not None:
        existing_folder(a.references, "data set folder")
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
    print("\n".join(summary_lines(res, Path(a.out))))
    return 0


# The numbers the verdict weighs, for the generators and the real clips (the rest: results.json).
KEY_METRICS = ("feature_distance", "dtw", "dtw_main", "agreement", "fid")
KEY_CANDIDATES = ("stc", "cgan", "real")


def summary_lines(results: dict, out: Path) -> list[str]:
    """A few lines for a person: where the report is, the verdict, the key means."""
    lines = [f"report: {out / 'report.md'} (every number: {out / 'results.json'})"]
    verdict = results.get("verdict") or {}
    if verdict.get("text"):
        lines.append("verdict: " + verdict["text"].replace("**", ""))
    if "earns_its_place" in verdict:
        lines.append(f"earns its place (issue 33's checks): {'yes' if verdict['earns_its_place'] else 'no'}")
    for name in KEY_CANDIDATES:
        means = results.get("summary", {}).get(name, {})
        shown = [f"{k} {means[k]['mean']:.3g}" for k in KEY_METRICS if k in means]
        if shown:
            lines.append(f"  {name}: " + ", ".join(shown))
    return lines
