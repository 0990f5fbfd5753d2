"""Command-line start-up, warm: `animgan build --help` and `animgan info OUT` on a small built
data set, each the median of several runs in fresh processes, beside the bare interpreter's
start (`python -c pass`) measured in the same run.  The CLI imports only what a command needs:
the target is under 0.5 s warm for both.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COLUMNS = ["case", "median_s", "min_s", "over_python_s"]
ANIMGAN = [sys.executable, "-m", "animgan"]
TARGET_S = 0.5


def _median(cmd: list[str], runs: int) -> tuple[float, float]:
    times = []
    subprocess.run(cmd, capture_output=True, check=False)  # warm the file cache
    for _ in range(runs):
        t = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=False)
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times)


def run(quick: bool) -> list[dict]:
    runs = 3 if quick else 7
    with tempfile.TemporaryDirectory() as d:
        sample, out = Path(d) / "sample", Path(d) / "out"
        subprocess.run(ANIMGAN + ["sample", "-o", str(sample)], capture_output=True, check=True)
        subprocess.run(
            ANIMGAN + ["build", str(sample / "bvh"), "-o", str(out), "--stages", "none", "-q"],
            capture_output=True,
            check=True,
        )
        base, base_min = _median([sys.executable, "-c", "pass"], runs)
        rows = [
            {
                "case": "python -c pass (reference)",
                "median_s": round(base, 3),
                "min_s": round(base_min, 3),
                "over_python_s": 0.0,
            }
        ]
        for case, args in (
            ("animgan build --help", ["build", "--help"]),
            ("animgan info OUT", ["info", str(out)]),
            ("animgan validate OUT", ["validate", str(out)]),
        ):
            med, lo = _median(ANIMGAN + args, runs)
            rows.append(
                {"case": case, "median_s": round(med, 3), "min_s": round(lo, 3), "over_python_s": round(med - base, 3)}
            )
    return rows


def summarize(rows: list[dict]) -> dict:
    lines = [
        f"{r['case']}: {r['median_s']:.2f} s warm (median), {r['over_python_s']:+.2f} s over the interpreter"
        + (
            ""
            if r["case"].startswith("python")
            else f" ({'under' if r['median_s'] < TARGET_S else 'OVER'} the {TARGET_S} s target)"
        )
        for r in rows
    ]
    return {"lines": lines}
