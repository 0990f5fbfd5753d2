"""`animgan build` (ingest only) as the corpus grows: 1/4, 1/2 and all of the 1,459 shared
Bandai-Namco set 2 BVH files (corpora/bandai_dataset-2 and bandai_dataset-2-more, every 4th / 2nd
file by name), and a synthetic stand-in twice that size: every file again as a perturbed copy
(each motion value plus Gaussian noise of SYNTH_NOISE in its own unit, cm or degrees: a copy that
near-duplicates its original, so it doubles every set of repeated takes, the hardest case for the
near-duplicate search).  Each build runs in a fresh child process into an empty folder.

Per size: seconds per file and per frame, each phase's share (report.json's timings), the
near-duplicate search's candidate pairs (duplicates.jobs) and verified pairs, and the peak RSS
of the build's own process (the row planning runs there; the workers are the fork server's
children, not the build's, so getrusage cannot see them).  The summary fits the growth exponent
of each over the sizes (log-log least squares: 1 is linear).  Quick: 1/8 and 1/4 only, no
stand-in.  Without the shared data (ANIMGAN_SHARED_DATA or ../shared/data) the benchmark says so
and returns no timings.  Wall times are the machine's: on shared cores they read high, the counts do not.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SETS = ("corpora/bandai_dataset-2", "corpora/bandai_dataset-2-more")
FRACTIONS = {True: (8, 4), False: (4, 2, 1)}  # every k-th file
SYNTH_NOISE = 0.05  # cm or degrees per motion value
PLANNING = "row planning (near-duplicates, splits)"
COLUMNS = [
    "files",
    "frames",
    "seconds",
    "ms_per_file",
    "us_per_frame",
    "inputs_pct",
    "planning_pct",
    "assembly_pct",
    "planning_s",
    "candidates",
    "verified_pairs",
    "peak_rss_MB",
]

# The child: one build, its candidate and verified pair counts taken where plan_rows asks for them.
CHILD = r"""
import json, resource, sys, time
a = json.loads(sys.argv[1])
from animgan.pipeline import duplicates
from animgan.pipeline.build import build
got = {}
jobs, passing = duplicates.jobs, duplicates.passing
duplicates.jobs = lambda prints: got.setdefault("jobs", jobs(prints))
duplicates.passing = lambda todo, answers: got.setdefault("passing", passing(todo, answers))
t = time.perf_counter()
m = build(a["paths"], a["out"], workers=a["workers"], progress=False)
seconds = time.perf_counter() - t
print(json.dumps({"seconds": seconds, "clips": m["totals"]["clips"], "frames": m["totals"]["frames"],
                  "inputs": m["totals"]["inputs"], "failed": m["totals"]["failed"],
                  "candidates": len(got.get("jobs", [])), "verified": len(got.get("passing", [])),
                  "peak_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def shared_root() -> Path:
    """The shared data folder (same rule as tests/conftest.py and bench_bvh)."""
    env = os.environ.get("ANIMGAN_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


def real_files(root: Path) -> list[Path]:
    """The set-2 BVH files, by name (the subsets are every k-th of this list)."""
    return sorted((f for s in SETS for f in (root / s).glob("*.bvh")), key=lambda f: f.name)


def copy_subset(files: list[Path], folder: Path) -> Path:
    """The files and their label sidecars (.json) copied into folder (a build reads folders)."""
    folder.mkdir(parents=True, exist_ok=True)
    for f in files:
        for g in (f, f.with_suffix(".json")):
            if g.exists():
                shutil.copyfile(g, folder / g.name)
    return folder


def perturbed(src: Path, dst: Path, rng: np.random.Generator) -> None:
    """src's BVH with every motion value moved by N(0, SYNTH_NOISE) (hierarchy and frame count kept)."""
    lines = src.read_text().splitlines()
    at = next(i for i, ln in enumerate(lines) if ln.startswith("Frame Time")) + 1
    motion = np.array([ln.split() for ln in lines[at:] if ln.strip()], dtype=np.float64)
    motion += rng.normal(0, SYNTH_NOISE, motion.shape)
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in motion)
    dst.write_text("\n".join(lines[:at]) + "\n" + body + "\n")


def synthetic(files: list[Path], folder: Path) -> Path:
    """Every file as it is and as a perturbed copy (sidecars kept), in folder."""
    copy_subset(files, folder)
    rng = np.random.default_rng(0)
    for f in files:
        perturbed(f, folder / f"{f.stem}_copy.bvh", rng)
        if f.with_suffix(".json").exists():
            shutil.copyfile(f.with_suffix(".json"), folder / f"{f.stem}_copy.json")
    return folder


def child_build(folder: Path, out: Path, workers: int) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    arg = json.dumps({"paths": [str(folder)], "out": str(out), "workers": workers})
    p = subprocess.run([sys.executable, "-c", CHILD, arg], capture_output=True, text=True, cwd=REPO, timeout=1800)
    if p.returncode != 0:
        raise RuntimeError(f"build child failed ({p.returncode}): {p.stderr.strip()[-800:]}")
    got = json.loads(p.stdout.strip().splitlines()[-1])
    current = (out / "CURRENT").read_text().strip()
    got["phases"] = json.loads((out / current / "report.json").read_text())["timings"]["build"]
    return got


def _row(case: str, r: dict) -> dict:
    phases, total = r["phases"], r["seconds"]
    pct = {k: round(100 * v / total, 1) for k, v in phases.items()}
    return {
        "case": case,
        "files": r["inputs"],
        "frames": r["frames"],
        "seconds": round(total, 2),
        "ms_per_file": round(1e3 * total / r["inputs"], 2),
        "us_per_frame": round(1e6 * total / max(r["frames"], 1), 1),
        "inputs_pct": pct.get("inputs (listing, cache lookup, reading)"),
        "planning_pct": pct.get(PLANNING),
        "assembly_pct": pct.get("assembly (shards, statistics)"),
        "planning_s": round(phases.get(PLANNING, 0.0), 3),
        "candidates": r["candidates"],
        "verified_pairs": r["verified"],
        "peak_rss_MB": round(r["peak_rss_kb"] / 1024, 1),
        "failed": r["failed"],
    }


def run(quick: bool) -> list[dict]:
    root = shared_root()
    files = real_files(root) if root.is_dir() else []
    if not files:
        return [{"case": "skipped", "note": f"shared set-2 BVH files not found under {root} (set ANIMGAN_SHARED_DATA)"}]
    workers = min(os.cpu_count() or 1, 8)
    rows = []
    with tempfile.TemporaryDirectory(prefix="animgan-bench-scale-") as tmp:
        work = Path(tmp)
        sizes = [(f"real_1/{k}" if k > 1 else "real_all", files[::k]) for k in FRACTIONS[quick]]
        for case, chosen in sizes:
            folder = copy_subset(chosen, work / case.replace("/", "_") / "in")
            rows.append(_row(case, child_build(folder, work / case.replace("/", "_") / "out", workers)))
            shutil.rmtree(folder.parent)
        if not quick:
            folder = synthetic(files, work / "synthetic" / "in")
            rows.append(_row("synthetic_2x", child_build(folder, work / "synthetic" / "out", workers)))
    return rows


def exponent(x: list[float], y: list[float]) -> float | None:
    """The slope of log y against log x (least squares): y ~ x ** slope."""
    ok = [(a, b) for a, b in zip(x, y) if a > 0 and b > 0]
    if len(ok) < 2 or len({a for a, _ in ok}) < 2:
        return None
    lx, ly = np.log([a for a, _ in ok]), np.log([b for _, b in ok])
    return round(float(np.polyfit(lx, ly, 1)[0]), 2)


def summarize(rows: list[dict]) -> dict:
    sized = [r for r in rows if r.get("files")]
    if not sized:
        return {"lines": [r.get("note", "no builds") for r in rows]}
    files = [r["files"] for r in sized]
    fits = {
        k: exponent(files, [r[k] for r in sized]) for k in ("seconds", "planning_s", "candidates", "verified_pairs")
    }
    lines = [
        "growth exponents over "
        + ", ".join(f"{n:,}" for n in files)
        + " files (1 = linear): "
        + ", ".join(f"{k} {v}" for k, v in fits.items())
    ]
    worst = max(sized, key=lambda r: r["planning_pct"] or 0)
    lines.append(f"row planning at most {worst['planning_pct']}% of a build ({worst['case']}; target under 10%)")
    by = {r["case"]: r for r in sized}
    quarter, whole = by.get("real_1/4"), by.get("real_all")
    ratio = None
    if quarter and whole:
        ratio = round(whole["ms_per_file"] / quarter["ms_per_file"], 2)
        lines.append(f"seconds per file, all 1,459 / a quarter: x{ratio} (target at most x1.15)")
    return {"lines": lines, "exponents": fits, "per_file_ratio": ratio}
