"""`animgan build`: peak memory at 1x and 10x the input, and wall time with 1 and 2 workers.

Every build runs in a fresh child process (`python -c ...`), into an empty output folder (no
parts reused), and the child reports its own figures:

  peak_rss_MB    getrusage(RUSAGE_SELF).ru_maxrss at the end (workers=1: all the work is in
                 that process), beside import_rss_MB, the same figure right after the imports
                 (the reference); build_rss_MB is the difference, what the build itself added
  seconds        the build() call only (interpreter start and imports excluded)

Memory: the build streams parts into shards of at most DEFAULT_SHARD_ROWS rows, so from one
shard's worth of input on, its peak should not grow with the data set; 10x is made by copying
the sample corpus ten times, each copy's files with j trailing newlines (every reader ignores
them) so that their SHA-256 differ and none is skipped as a duplicate.

Scaling: the same corpus built with workers=1 and workers=2; efficiency = t1 / (2 * t2).  With
Ray installed, the same corpus is also built with executor="ray" on a local 2-CPU Ray (startup
timed apart) and its shard hashes compared with the local build's.  The load average is in each
row: on a machine whose cores are shared, wall times (and the scaling) read low.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
QUICK_FORMATS = ["bvh", "joint_csv", "ntu", "optitrack", "vicon"]  # mmm is half the CPU time: full only
COPIES = 10
MEMORY_POINTS = (1, 5, COPIES)  # corpus sizes, in copies, for the peak-memory builds
SCALING_COPIES = {True: 1, False: 3}  # corpus size (in copies) for the 1 vs 2 worker timing
REPEATS = {True: 1, False: 2}  # best of N for the timings
COLUMNS = [
    "inputs",
    "input_MB",
    "clips",
    "shards",
    "seconds",
    "peak_rss_MB",
    "import_rss_MB",
    "build_rss_MB",
    "rss_growth",
    "scaling_eff",
    "startup_s",
    "same_output",
]

# The child: imports first (their peak is the reference), then one build; figures as JSON on stdout.
CHILD = r"""
import json, resource, sys, time
a = json.loads(sys.argv[1])
from animgan.adapters.base import adapters
from animgan.pipeline.build import build
adapters()                                   # import every adapter before the reference figure
ray_startup = None
if a["executor"] == "ray":
    import ray
    t = time.perf_counter()
    ray.init(num_cpus=a["workers"], include_dashboard=False, log_to_driver=False)
    ray_startup = time.perf_counter() - t
import_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t, c = time.perf_counter(), time.process_time()
# copies of one corpus are near-duplicates of each other: kept, so the figures scale with the copies
m = build(a["paths"], a["out"], workers=a["workers"], progress=False, executor=a["executor"], keep_duplicates=True)
seconds, cpu = time.perf_counter() - t, time.process_time() - c
if a["executor"] == "ray":
    ray.shutdown()
print(json.dumps({"seconds": seconds, "cpu_s": cpu, "import_rss_kb": import_rss, "ray_startup_s": ray_startup,
                  "peak_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "children_rss_kb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
                  "clips": m["totals"]["clips"], "failed": m["totals"]["failed"],
                  "duplicates": m["totals"]["duplicates"], "inputs": m["totals"]["inputs"],
                  "shards": [s["sha256"] for s in m["shards"]]}))
"""


def child_build(paths: list[Path], out: Path, workers: int, executor: str = "local") -> dict:
    """One build in a fresh interpreter; its figures (raises with the child's stderr on failure)."""
    shutil.rmtree(out, ignore_errors=True)
    arg = json.dumps({"paths": [str(p) for p in paths], "out": str(out), "workers": workers, "executor": executor})
    p = subprocess.run([sys.executable, "-c", CHILD, arg], capture_output=True, text=True, cwd=REPO, timeout=900)
    if p.returncode != 0:
        raise RuntimeError(f"build child failed ({p.returncode}): {p.stderr.strip()[-800:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def best_build(paths: list[Path], out: Path, workers: int, repeats: int, executor: str = "local") -> dict:
    runs = [child_build(paths, out, workers, executor) for _ in range(max(1, repeats))]
    return min(runs, key=lambda r: r["seconds"])


def write_base(folder: Path, quick: bool) -> Path:
    from animgan.pipeline.sample_corpus import write_corpus

    write_corpus(folder, seed=0, formats=QUICK_FORMATS if quick else None)
    return folder


def make_copies(base: Path, folder: Path, copies: int) -> list[Path]:
    """`copies` copies of `base` (sidecars included) under folder/copyNN/; copy j's inputs get j
    trailing newlines, so each copy's files hash differently.  Returns the copy folders."""
    from animgan.pipeline.inputs import list_inputs

    out = []
    for j in range(copies):
        dst = folder / f"copy{j:02d}"
        if not dst.is_dir():
            shutil.copytree(base, dst)
            files, _, _ = list_inputs([dst])
            for f in files:
                with open(f, "ab") as fh:
                    fh.write(b"\n" * j)
        out.append(dst)
    return out


def input_mb(paths: list[Path]) -> float:
    from animgan.pipeline.inputs import list_inputs

    files, _, _ = list_inputs(paths)
    return sum(f.stat().st_size for f in files) / 1e6


def _mb(kb: int) -> float:
    return kb / 1024.0  # Linux ru_maxrss is in KiB


def _row(case: str, paths: list[Path], r: dict, workers: int, executor: str = "local") -> dict:
    return {
        "case": case,
        "executor": executor,
        "workers": workers,
        "inputs": r["inputs"],
        "input_MB": round(input_mb(paths), 1),
        "clips": r["clips"],
        "shards": len(r["shards"]),
        "failed": r["failed"],
        "duplicates": r["duplicates"],
        "seconds": r["seconds"],
        "cpu_s": r["cpu_s"],
        "peak_rss_MB": _mb(r["peak_rss_kb"]),
        "import_rss_MB": _mb(r["import_rss_kb"]),
        "build_rss_MB": _mb(r["peak_rss_kb"] - r["import_rss_kb"]),
        "workers_peak_rss_MB": _mb(r["children_rss_kb"]) if r["children_rss_kb"] else None,
        "load": [round(x, 2) for x in os.getloadavg()],
        "shard_sha256": r["shards"],
    }


def run(quick: bool) -> list[dict]:
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="animgan-bench-build-") as tmp:
        tmp_p = Path(tmp)
        base = write_base(tmp_p / "base", quick)
        copies = make_copies(base, tmp_p / "x", COPIES)

        # memory: 1x vs 10x, one worker (the whole build in the measured process)
        # (5x too: the 1x corpus is under one shard's worth, so 1x -> 5x includes filling the
        # first shard's buffer; from 5x to 10x only the data grows)
        one = _row("memory_1x", copies[:1], child_build(copies[:1], tmp_p / "out", 1), 1)
        mem = [one]
        for k in MEMORY_POINTS[1:]:
            r = _row(f"memory_{k}x", copies[:k], child_build(copies[:k], tmp_p / "out", 1), 1)
            r["rss_growth"] = r["build_rss_MB"] / one["build_rss_MB"] if one["build_rss_MB"] > 0 else None
            r["clips_ratio"] = r["clips"] / one["clips"] if one["clips"] else None
            mem.append(r)
        rows += mem

        # scaling: 1 vs 2 local workers on the same corpus
        corpus = copies[: SCALING_COPIES[quick]]
        if quick:  # the 1x memory build is this very build (one worker, a fresh child): reuse it
            w1 = {**one, "case": "workers_1"}
        else:
            w1 = _row("workers_1", corpus, best_build(corpus, tmp_p / "out", 1, REPEATS[quick]), 1)
        w2 = _row("workers_2", corpus, best_build(corpus, tmp_p / "out", 2, REPEATS[quick]), 2)
        w2["scaling_eff"] = w1["seconds"] / (2 * w2["seconds"])
        w2["same_output"] = w2["shard_sha256"] == w1["shard_sha256"]
        rows += [w1, w2]

        if importlib.util.find_spec("ray") is None:
            rows.append(
                {
                    "case": "ray_2cpu",
                    "executor": "ray",
                    "seconds": None,
                    "error": "ray not installed (pip install 'animgan[ray]')",
                }
            )
        else:
            try:
                r = best_build(corpus, tmp_p / "out", 2, REPEATS[quick], executor="ray")
                ray_row = _row("ray_2cpu", corpus, r, 2, "ray")
                ray_row.update(
                    startup_s=r["ray_startup_s"],
                    same_output=r["shards"] == w2["shard_sha256"],
                    over_local_2=ray_row["seconds"] / w2["seconds"],
                )
                ray_row["peak_rss_MB"] = ray_row["import_rss_MB"] = ray_row["build_rss_MB"] = None  # driver only
            except RuntimeError as e:  # a Ray that cannot start here is a recorded failure
                ray_row = {"case": "ray_2cpu", "executor": "ray", "seconds": None, "error": str(e)}
            rows.append(ray_row)
    for r in rows:
        if r.get("seconds") is None and r.get("error"):
            r["seconds_error"] = r["error"]  # run.py shows FAIL(reason) for a None metric
    return rows


def summarize(rows: list[dict]) -> dict:
    by = {r["case"]: r for r in rows}
    lines = []
    mem = [by[f"memory_{k}x"] for k in MEMORY_POINTS if f"memory_{k}x" in by]
    for r in mem:
        lines.append(
            f"memory {r['case'][7:]:>3s}: {r['inputs']:4d} inputs, {r['input_MB']:5.0f} MB, {r['clips']:4d} clips, "
            f"{r['shards']} shard(s): peak {r['peak_rss_MB']:.0f} MB = {r['import_rss_MB']:.0f} MB after "
            f"imports + {r['build_rss_MB']:.0f} MB build"
            + (
                f" (x{r['rss_growth']:.2f} the 1x build memory for x{r['clips_ratio']:.1f} the clips)"
                if r.get("rss_growth")
                else ""
            )
        )
    if len(mem) >= 3:
        lines.append(
            f"memory {mem[-2]['case'][7:]} -> {mem[-1]['case'][7:]} (both over one shard's worth): build "
            f"memory x{mem[-1]['build_rss_MB'] / mem[-2]['build_rss_MB']:.2f} for "
            f"x{mem[-1]['clips'] / mem[-2]['clips']:.1f} the clips"
        )
    bad = [r["case"] for r in mem if r["failed"] or r["duplicates"]]
    if bad:
        lines.append(f"warning: failed or duplicate inputs in {bad}: the copies are not all distinct inputs")
    ten = mem[-1] if mem else None
    w1, w2 = by.get("workers_1"), by.get("workers_2")
    if w1 and w2:
        lines.append(
            f"scaling: {w1['inputs']} inputs, 1 worker {w1['seconds']:.1f} s (CPU {w1['cpu_s']:.1f} s), "
            f"2 workers {w2['seconds']:.1f} s: efficiency t1/(2 t2) = {w2['scaling_eff']:.2f}; same shards: "
            f"{w2['same_output']}; load average {w2['load']} on {os.cpu_count()} CPUs"
        )
    ray_row = by.get("ray_2cpu")
    if ray_row and ray_row.get("seconds"):
        lines.append(
            f"ray (local, 2 CPUs): build {ray_row['seconds']:.1f} s (+ {ray_row['startup_s']:.1f} s Ray "
            f"startup) vs local 2 workers {w2['seconds']:.1f} s (x{ray_row['over_local_2']:.2f}); same "
            f"shards: {ray_row['same_output']}"
        )
    elif ray_row:
        lines.append(f"ray: n/a ({ray_row.get('error')})")
    return {
        "lines": lines,
        "rss_growth_10x": ten.get("rss_growth") if ten else None,
        "scaling_eff": w2.get("scaling_eff") if w2 else None,
        "ray_over_local": ray_row.get("over_local_2") if ray_row else None,
    }
