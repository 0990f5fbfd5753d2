"""`animgan build` end to end, as the user runs it, beside pybvh's parse + world positions.
(Over 400 lines: most of it is this description of each figure and the child-process CPU
accounting, which only make sense side by side.)

Each build is `python -m animgan build PATHS -o OUT --stages none -q --workers N` in a fresh
process, into a fresh OUT: interpreter and CLI start, listing and hashing the inputs, the
workers, the part files, assembly, manifest, report and README - everything the user waits for.
N = 0 (in the CLI process), 1 and 2; best of REPEATS by wall time.  Per build:

  seconds        wall time of the whole command (perf_counter around it)
  cpu_s          user + system CPU of the command and all its descendants (RUSAGE_CHILDREN of
                 this process, before and after).  The pool workers are children of the
                 forkserver, which the CLI never reaps: on Linux this process makes itself a
                 child subreaper (prctl) during the benchmark, so the forkserver, orphaned when
                 the CLI exits, is reaped here and its workers' CPU time counted
  parent_cpu_s   the CLI process alone (getrusage(RUSAGE_SELF) in an atexit hook: the command
                 is run as `python -c <hook; runpy.run_module("animgan")>`, which is what
                 `python -m animgan` does, plus that hook)
  build_s        report.json's "seconds" (inside build(): from listing the inputs to the report);
                 seconds - build_s is interpreter start, imports, lock, README and exit
  ms_per_file    seconds / inputs;  fps: source frames / seconds (cpu_fps: / cpu_s)

After the 2-worker builds, the same build is run again over the last one (the row "rebuild,
nothing changed"): every part and every near-duplicate answer is reused, so it times the listing,
the cache lookups, row planning and the assembly alone.

Source frames are the manifest's per-input `source_frames` (what the adapters read, before
resampling), over the inputs read (ok and byte-duplicate).

Reference, in the same run: pybvh.read_bvh_file(world_up="+y") + Bvh.node_positions() (parse and
world positions of every node, pybvh's fastest configuration; see bench_bvh) on the same BVH
files, in this process, best of REPEATS per file; the files pybvh cannot parse are skipped and
counted.  Those files are then built on their own too (one worker, named one by one on the
command line: the row "build_workers_1 pybvh's files"): over_pybvh = that build's frames/s over
pybvh's on the same files (wall; cpu_over_pybvh: by CPU time).
The row "workers' imports (fork server preload)" times a fresh interpreter importing what a
worker loads before its first input (pipeline.fork_server.PRELOAD), best of REPEATS: no build
starts reading sooner, and on pybvh's files it is beside pybvh's whole time.
scaling = t(workers 1) / t(workers 2) by wall time (the target is >= 1.8 on 2 cores): read it
beside the load average in each row, since wall times are only meaningful on idle cores.

Quick: /work/shared/data/bvh only; full: it and the labelled corpora (corpora/*).  Without the
shared data (ANIMGAN_SHARED_DATA or ../shared/data) the benchmark says so and returns no timings.
Children run with this interpreter in a temporary folder: they time the animgan this Python
imports (the summary names the folder of its command line and of its pipeline).  PYTHONPATH does
not change that for an editable install (its finder maps the subpackages: `animgan.pipeline`
would still come from the installed tree); to time another checkout, give it its own venv
(`pip install --no-deps -e <tree>` in a venv whose .pth adds this one's site-packages).
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
REPEATS = {True: 2, False: 2}  # best of N (builds and pybvh per file)
WORKERS = (0, 1, 2)
SAME_FILES = "build_workers_1 pybvh's files"
REBUILD = "rebuild, nothing changed"
IMPORTS = "workers' imports (fork server preload)"
TIMEOUT_S = 1800
COLUMNS = [
    "workers",
    "inputs",
    "frames",
    "seconds",
    "cpu_s",
    "parent_cpu_s",
    "build_s",
    "ms_per_file",
    "cpu_ms_per_file",
    "fps",
    "cpu_fps",
    "over_pybvh",
    "cpu_over_pybvh",
    "scaling",
    "load1",
]

# `python -m animgan`, with the CLI process's own CPU time written at exit (atexit runs after
# main() returns or raises SystemExit; the hook is registered first, so it runs last).
WRAP = r"""
import atexit, json, os, resource, runpy, sys
def _usage(path=os.environ["ANIMGAN_BENCH_RUSAGE"]):
    s = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    with open(path, "w") as f:
        json.dump({"self_cpu_s": s.ru_utime + s.ru_stime, "children_cpu_s": c.ru_utime + c.ru_stime,
                   "self_rss_kb": s.ru_maxrss}, f)
atexit.register(_usage)
sys.argv = ["animgan", *sys.argv[1:]]
runpy.run_module("animgan", run_name="__main__", alter_sys=True)
"""

WHICH = (
    "import os, animgan.cli, animgan.pipeline.build as b; up = lambda m: os.path.dirname(os.path.dirname("
    "os.path.realpath(m.__file__))); print(up(animgan.cli), '(pipeline:', up(b) + ')')"
)


def data_root() -> Path:
    """The shared data folder (same rule as tests/conftest.py and bench_bvh)."""
    env = os.environ.get("ANIMGAN_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


def input_paths(root: Path, quick: bool) -> list[Path]:
    """The folders built: bvh/ (quick), and the labelled corpora beside it (full)."""
    paths = [root / "bvh"]
    if not quick:
        paths += sorted(p for p in (root / "corpora").glob("*") if p.is_dir())
    return [p for p in paths if p.is_dir()]


def load1() -> float | None:
    return round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None


def one_build(paths: list[Path], out: Path, workers: int, tmp: Path, fresh: bool = True) -> dict:
    """One `animgan build` into a fresh `out` (fresh=False: over the build there, a rebuild); its
    figures (raises with its stderr on failure)."""
    if fresh:
        shutil.rmtree(out, ignore_errors=True)
    usage = tmp / "rusage.json"
    usage.unlink(missing_ok=True)
    cmd = [sys.executable, "-c", WRAP, "build", *map(str, paths), "-o", str(out)]
    cmd += ["--stages", "none", "-q", "--workers", str(workers)]
    env = {**os.environ, "ANIMGAN_BENCH_RUSAGE": str(usage)}
    load_before = load1()
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        stdout, stderr = p.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        raise RuntimeError(f"build ran past {TIMEOUT_S} s") from None
    seconds = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"build failed ({p.returncode}): {stderr.decode(errors='replace').strip()[-800:]}")
    from animgan.schemas import manifest as mf

    m = json.loads((mf.snapshot(out) / mf.MANIFEST).read_text())
    report = json.loads((mf.snapshot(out) / mf.REPORT).read_text())
    u = json.loads(usage.read_text()) if usage.is_file() else {}
    read = [i for i in m["inputs"] if i["status"] in ("ok", "duplicate")]
    return {
        "seconds": seconds,
        "build_s": report.get("seconds"),
        "parent_cpu_s": u.get("self_cpu_s"),
        "inputs": m["totals"]["inputs"],
        "ok": m["totals"]["ok"],
        "failed": m["totals"]["failed"],
        "duplicates": m["totals"]["duplicates"],
        "clips": m["totals"]["clips"],
        "shards": len(m["shards"]),
        "frames": sum(int(i.get("source_frames") or 0) for i in read),
        "bvh_read": [i["path"] for i in read if i["adapter"] == "bvh"],
        "timings": report.get("timings") or {},
        "load_before": load_before,
        "stdout_tail": stdout.decode(errors="replace").strip().splitlines()[-1:],
    }


PR_SET_CHILD_SUBREAPER = 36


def subreaper(on: bool) -> bool:
    """Make this process the reaper of its orphaned descendants (Linux); whether it is."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, int(on), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def reap_orphans(deadline_s: float = 30.0) -> int:
    """Wait for the orphans a build left (its forkserver, resource tracker), so their CPU time
    lands in RUSAGE_CHILDREN; this process runs no other child at this point.  How many."""
    n, end = 0, time.monotonic() + deadline_s
    while time.monotonic() < end:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return n
        if pid:
            n += 1
        else:
            time.sleep(0.01)
    return n


def timed_build(paths: list[Path], out: Path, workers: int, tmp: Path, fresh: bool = True) -> dict:
    """one_build with the CPU time of the whole process tree (RUSAGE_CHILDREN difference)."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = one_build(paths, out, workers, tmp, fresh)
    r["orphans_reaped"] = reap_orphans()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    r["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return r


def pybvh_reference(files: list[str], repeats: int) -> dict:
    """pybvh parse + world positions of every node, per file best of `repeats` (wall and CPU)."""
    import pybvh

    wall = cpu = 0.0
    frames = done = 0
    failed: dict[str, int] = {}
    per_file_ms: list[float] = []
    parsed: list[str] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for f in files:
            best_t = best_c = float("inf")
            try:
                for _ in range(max(1, repeats)):
                    c0, t0 = time.process_time(), time.perf_counter()
                    pos = pybvh.read_bvh_file(f, world_up="+y", warn_on_world_up_disagreement=False).node_positions()
                    best_t = min(best_t, time.perf_counter() - t0)
                    best_c = min(best_c, time.process_time() - c0)
            except Exception as e:  # pybvh raises ValueError, IndexError, ... per file
                why = f"{type(e).__name__}: {str(e).replace(f, Path(f).name)[:80]}"
                failed[why] = failed.get(why, 0) + 1
                continue
            wall, cpu, frames, done = wall + best_t, cpu + best_c, frames + int(pos.shape[0]), done + 1
            per_file_ms.append(1e3 * best_t)
            parsed.append(f)
    return {
        "parsed": parsed,
        "files": done,
        "failed": sum(failed.values()),
        "failure_reasons": failed,
        "frames": frames,
        "seconds": wall,
        "cpu_s": cpu,
        "fps": frames / wall if wall else None,
        "cpu_fps": frames / cpu if cpu else None,
        "median_ms_per_file": statistics.median(per_file_ms) if per_file_ms else None,
    }


def imports_floor(repeats: int) -> dict:
    """Wall seconds of a fresh interpreter importing what a worker needs before its first input
    (pipeline.fork_server.PRELOAD), best of `repeats`: the floor under any build's start."""
    from animgan.pipeline.fork_server import PRELOAD

    code = "import " + ", ".join(PRELOAD)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=TIMEOUT_S)
        times.append(time.perf_counter() - t)
    return {"case": IMPORTS, "seconds": min(times), "all_seconds": [round(x, 3) for x in times], "load1": load1()}


def _build_row(workers: int, r: dict) -> dict:
    n = r["inputs"] or 1
    return {
        "case": f"build_workers_{workers}",
        "workers": workers,
        "inputs": r["inputs"],
        "ok": r["ok"],
        "failed": r["failed"],
        "duplicates": r["duplicates"],
        "clips": r["clips"],
        "shards": r["shards"],
        "frames": r["frames"],
        "seconds": r["seconds"],
        "cpu_s": r["cpu_s"],
        "parent_cpu_s": r["parent_cpu_s"],
        "build_s": r["build_s"],
        "outside_build_s": r["seconds"] - r["build_s"] if r["build_s"] is not None else None,
        "ms_per_file": 1e3 * r["seconds"] / n,
        "cpu_ms_per_file": 1e3 * r["cpu_s"] / n,
        "fps": r["frames"] / r["seconds"],
        "cpu_fps": r["frames"] / r["cpu_s"] if r["cpu_s"] else None,
        "all_seconds": r["all_seconds"],
        "orphans_reaped": r["orphans_reaped"],
        "timings": r.get("timings") or {},
        "load1": r["load_before"],
        "load": [round(x, 2) for x in os.getloadavg()],
    }


def run(quick: bool) -> list[dict]:
    root = data_root()
    paths = input_paths(root, quick)
    if not paths:
        return [{"case": "skipped", "note": f"shared data not found at {root} (set ANIMGAN_SHARED_DATA)"}]
    rows: list[dict] = []
    reaper = subreaper(True)
    try:
        rows, builds, ref = _run(paths, quick, reaper)
    finally:
        if reaper:
            subreaper(False)
    for r in rows:  # like for like: the build of the very files pybvh parsed
        if r["case"] == SAME_FILES and ref and ref.get("fps") and r.get("fps"):
            r["over_pybvh"] = r["fps"] / ref["fps"]
            r["cpu_over_pybvh"] = r["cpu_fps"] / ref["cpu_fps"] if r.get("cpu_fps") and ref["cpu_fps"] else None
    if 1 in builds and 2 in builds:
        two = next(r for r in rows if r["case"] == "build_workers_2")
        two["scaling"] = builds[1]["seconds"] / builds[2]["seconds"]
    return rows


def _run(paths: list[Path], quick: bool, reaper: bool) -> tuple[list[dict], dict[int, dict], dict | None]:
    rows: list[dict] = []
    ref: dict | None = None
    with tempfile.TemporaryDirectory(prefix="animgan-bench-e2e-") as d:
        tmp = Path(d)
        which = subprocess.run([sys.executable, "-c", WHICH], cwd=tmp, capture_output=True, text=True)
        animgan_at = which.stdout.strip() or f"? ({which.stderr.strip()[-200:]})"
        builds: dict[int, dict] = {}
        for w in WORKERS:
            runs = []
            for _ in range(REPEATS[quick]):
                try:
                    runs.append(timed_build(paths, tmp / "out", w, tmp))
                except RuntimeError as e:
                    rows.append({"case": f"build_workers_{w}", "workers": w, "seconds": None, "seconds_error": str(e)})
                    break
            if runs:
                best = min(runs, key=lambda r: r["seconds"])
                best["all_seconds"] = [round(r["seconds"], 3) for r in runs]
                builds[w] = best
                rows.append(_build_row(w, best))
        if builds.get(WORKERS[-1]):  # the same build again over the last one: nothing to read or check
            runs = [timed_build(paths, tmp / "out", WORKERS[-1], tmp, fresh=False) for _ in range(REPEATS[quick])]
            best = min(runs, key=lambda r: r["seconds"])
            best["all_seconds"] = [round(r["seconds"], 3) for r in runs]
            rows.append({**_build_row(WORKERS[-1], best), "case": REBUILD})
        shutil.rmtree(tmp / "out", ignore_errors=True)
        rows.append(imports_floor(REPEATS[quick]))
        bvh_files = next((b["bvh_read"] for b in builds.values()), [])
        try:
            ref = pybvh_reference(bvh_files, REPEATS[quick])
            rows.append(
                {
                    "case": "pybvh parse+positions",
                    "inputs": ref["files"],
                    "frames": ref["frames"],
                    "seconds": ref["seconds"],
                    "cpu_s": ref["cpu_s"],
                    "ms_per_file": 1e3 * ref["seconds"] / ref["files"] if ref["files"] else None,
                    "cpu_ms_per_file": 1e3 * ref["cpu_s"] / ref["files"] if ref["files"] else None,
                    "fps": ref["fps"],
                    "cpu_fps": ref["cpu_fps"],
                    "pybvh_failed": ref["failed"],
                    "pybvh_failure_reasons": ref["failure_reasons"],
                    "bvh_inputs": len(bvh_files),
                    "median_ms_per_file": ref["median_ms_per_file"],
                    "load1": load1(),
                }
            )
            if ref["parsed"]:  # the like-for-like build: only the files pybvh parses, one worker
                runs = [
                    timed_build([Path(f) for f in ref["parsed"]], tmp / "out", 1, tmp) for _ in range(REPEATS[quick])
                ]
                best = min(runs, key=lambda r: r["seconds"])
                best["all_seconds"] = [round(r["seconds"], 3) for r in runs]
                row = _build_row(1, best)
                row["case"] = SAME_FILES
                rows.append(row)
                shutil.rmtree(tmp / "out", ignore_errors=True)
        except ImportError:
            rows.append({"case": "pybvh parse+positions", "fps": None, "fps_error": "pybvh not installed"})
    for r in rows:
        r["animgan"] = animgan_at
        r["paths"] = [str(p) for p in paths]
        r["workers_cpu_counted"] = reaper
    return rows, builds, ref


def summarize(rows: list[dict]) -> dict:
    if rows and rows[0]["case"] == "skipped":
        return {"lines": [f"skipped: {rows[0]['note']}"], "skipped": True}
    by = {r["case"]: r for r in rows}
    ref = by.get("pybvh parse+positions", {})
    lines = [f"animgan under test: {rows[0].get('animgan')}; inputs: {', '.join(rows[0].get('paths', []))}"]
    for w in WORKERS:
        r = by.get(f"build_workers_{w}")
        if not r or r.get("seconds") is None:
            lines.append(f"workers {w}: FAILED {r.get('seconds_error') if r else 'not run'}")
            continue
        lines.append(
            f"workers {w}: {r['inputs']} inputs ({r['failed']} refused, {r['duplicates']} byte-duplicates), "
            f"{r['frames']:,} source frames: {r['seconds']:.2f} s wall (runs {r['all_seconds']}; "
            f"{r['outside_build_s']:.2f} s outside build()), CPU {r['cpu_s']:.2f} s of which the CLI "
            f"process {r['parent_cpu_s']:.2f} s; {r['ms_per_file']:.1f} ms/file wall, "
            f"{r['cpu_ms_per_file']:.1f} ms/file CPU; {r['fps']:,.0f} frames/s "
            f"(CPU {r['cpu_fps']:,.0f}); load1 {r['load1']} -> {r['load'][0]}"
        )
    if ref.get("fps"):
        lines.append(
            f"pybvh parse + world positions: {ref['inputs']} of {ref['bvh_inputs']} BVH inputs "
            f"(skipped {ref['pybvh_failed']} it cannot parse), {ref['frames']:,} frames: {ref['fps']:,.0f} "
            f"frames/s wall, {ref['cpu_fps']:,.0f} CPU; median {ref['median_ms_per_file']:.2f} ms/file"
        )
        for why, n in sorted(ref["pybvh_failure_reasons"].items(), key=lambda kv: -kv[1]):
            lines.append(f"  {n:4d} x {why}")
    elif ref:
        lines.append(f"pybvh: n/a ({ref.get('fps_error')})")
    one, two, same = by.get("build_workers_1"), by.get("build_workers_2"), by.get(SAME_FILES)
    out: dict = {"lines": lines}
    if same and same.get("over_pybvh"):
        met = same["over_pybvh"] >= 1
        lines.append(
            f"target 1 worker >= pybvh frames/s on the same {same['inputs']} files: `animgan build` "
            f"{same['seconds']:.2f} s ({same['outside_build_s']:.2f} s outside build()), {same['fps']:,.0f} vs "
            f"{ref['fps']:,.0f} frames/s = {same['over_pybvh']:.2f}x wall ({same['cpu_over_pybvh']:.2f}x by CPU "
            f"time) {'MET' if met else 'NOT MET'}; over all inputs 1 worker reads "
            f"{one['fps'] if one else float('nan'):,.0f} frames/s"
        )
        if by.get(IMPORTS):
            lines.append(
                f"  (a fresh interpreter importing what each worker needs before its first input: "
                f"{by[IMPORTS]['seconds']:.2f} s, runs {by[IMPORTS]['all_seconds']}; pybvh's whole parse + positions "
                f"of those {same['inputs']} files: {ref['seconds']:.2f} s)"
            )
        out["over_pybvh_w1"], out["cpu_over_pybvh_w1"] = same["over_pybvh"], same["cpu_over_pybvh"]
    t = (one or {}).get("timings") or {}
    per = t.get("per_input") or {}
    if per.get("outside_inner_ms"):
        cpu, o = per["cpu_s"], per["outside_inner_ms"]
        lines.append(
            "where the time goes, 1 worker (report.json timings, CPU s over "
            f"{per['inputs_read']} reads): "
            + ", ".join(f"{k} {v:.2f}" for k, v in cpu.items())
            + "; build phases (wall s): "
            + ", ".join(f"{k} {v:.2f}" for k, v in t.get("build", {}).items())
        )
        lines.append(
            f"target per-input overhead outside the inner path < 5 ms: median {o['median']:.2f} ms "
            f"(p90 {o['p90']:.2f}) {'MET' if o['median'] < 5 else 'NOT MET'}"
        )
        out["outside_inner_median_ms"] = o["median"]
    if by.get(REBUILD):
        r, phases = by[REBUILD], (by[REBUILD].get("timings") or {}).get("build", {})
        lines.append(
            f"{REBUILD} ({r['workers']} workers): {r['seconds']:.2f} s wall (runs {r['all_seconds']}); phases "
            + ", ".join(f"{k} {v:.2f}" for k, v in phases.items())
        )
    if two and two.get("scaling"):
        lines.append(
            f"target 2 workers >= 1.8x 1 worker: t1/t2 = {two['scaling']:.2f} "
            f"{'MET' if two['scaling'] >= 1.8 else 'NOT MET'} (load1 {one['load1']} / {two['load1']} on "
            f"{os.cpu_count()} CPUs; CLI process CPU {one['parent_cpu_s']:.1f} s / {two['parent_cpu_s']:.1f} s "
            f"is serial)"
        )
        out["scaling"] = two["scaling"]
    return out
