"""`python tools/eval_table.py REPORT [REPORT...] [--readme README.md]`: the evaluation tables of
`make evaluate`'s reports (results.json), with each report's verdict and issue 33's checks, and
the commit the tree was at; with --readme, written into README.md between its
`<!-- eval-table -->` markers (the numbers a document shows come from this command, never typed)."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

ROWS = (  # (metric key, row title)
    ("fid", "FID vs real train (lower)"),
    ("agreement", "Recogniser agreement (higher)"),
    ("feature_distance", "Feature distance to reference"),
    ("d_reference", "Distance to reference m"),
    ("d_nearest_train", "Distance to nearest train clip m"),
    ("sample_spread", "Sample spread m"),
    ("err_hands", "Hands' distance to reference m"),
    ("err_arms", "Arms' distance to reference m"),
    ("err_legs", "Legs' distance to reference m"),
    ("dtw", "DTW m"),
    ("jitter", "Jitter m/s^3"),
    ("contact", "Foot contact fraction"),
    ("speed_ratio_min", "Speed ratio, slowest label"),
    ("speed_ratio_max", "Speed ratio, fastest label"),
)
MARK = re.compile(r"(<!-- eval-table -->\n).*?(\n<!-- /eval-table -->)", re.S)


def commit() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True)
        return rev.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _cell(iv: dict | None) -> str:
    if not iv or iv.get("mean") is None:
        return "-"
    half = iv["hi"] - iv["mean"]
    return f"{iv['mean']:.3g} ± {half:.2g}" if half else f"{iv['mean']:.3g}"


def table(results: dict, title: str) -> str:
    s = results["summary"]
    names = list(s)
    src = results.get("references_from") or {}
    left = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in (src.get("left_out") or {}).items() if n)
    lines = [
        f"**{title}**: {results['n_refs']} references from `{src.get('build', results['shards'])}` "
        f"({src.get('split', 'test')}{'; left out: ' + left if left else ''}), {results['repeats']} repeats, "
        f"mean ± 95% half-width; distances on {results.get('distances', 'hip-relative positions')}; DTW over "
        f"{results.get('dtw_joints', 'the main joints')}.",
        "",
        "| metric | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    lines += [f"| {t} | " + " | ".join(_cell(s[n].get(k)) for n in names) + " |" for k, t in ROWS if k in s[names[0]]]
    v = results.get("verdict") or {}
    lines += ["", v.get("text", "")]
    if v.get("checks"):
        lines += [
            "",
            f"The generator {'earns' if v['earns_its_place'] else 'does not earn'} its place here:",
            *[f"- {'yes' if ok else 'NO'}: {v['why'][k]}" for k, ok in v["checks"].items()],
        ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reports", nargs="+", type=Path)
    ap.add_argument("--readme", type=Path, default=None)
    a = ap.parse_args(argv)
    parts, verdicts = [], []
    for folder in a.reports:
        res = json.loads((folder / "results.json").read_text())
        title = (
            "The build's test split"
            if (res.get("references_from") or {}).get("split", "test") == "test"
            else "Other takes"
        )
        parts.append(table(res, title))
        verdicts.append((res.get("verdict") or {}).get("earns_its_place"))
    both = all(verdicts) and None not in verdicts
    text = "\n\n".join(
        [f"Measured with `make evaluate` at commit {commit()} (`python tools/eval_table.py` wrote this)."]
        + parts
        + [
            f"**On {'both' if len(parts) > 1 else 'this'} reference set(s) the generator {'earns' if both else 'does not earn'} its place.**"
        ]
    )
    print(text)
    if a.readme:
        old = a.readme.read_text()
        if not MARK.search(old):
            print(f"{a.readme}: no <!-- eval-table --> markers", file=sys.stderr)
            return 1
        a.readme.write_text(MARK.sub(lambda m: m.group(1) + text + m.group(2), old))
    return 0


if __name__ == "__main__":
    sys.exit(main())
