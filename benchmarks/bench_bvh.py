"""BVH ingest throughput, in source frames per second, file by file.

Four paths are timed on the same files, best of N, by wall clock (time.perf_counter: the
numbers the table shows) and by this process's CPU time (time.process_time: the JSON's *_cpu_s
and the summary's CPU-time ratios, which stay meaningful when other jobs share the cores):

  animgan_e2e    file -> bvh.read_takes -> clips.take_to_clips -> build.clips_to_table ->
                 shards.validate_table: the whole way to validated shard rows
  animgan_parse  bvh.read + bvh_kinematics.world: parse and world positions of every node
  pybvh          pybvh.read_bvh_file + Bvh.node_positions() (world positions of every node)
  pybvh_parse    pybvh.read_bvh_file alone (the issue's target reads "pybvh at parsing alone";
                 its "about 40,000 frames/s" matches parse plus positions, so both are shown)
  bvhio          bvhio.readAsHierarchy + PositionWorld of every joint for every frame

pybvh is given world_up="+y" so it skips its up-axis detection: its fastest configuration, so the
target (animgan end to end beats pybvh) is checked against the hardest baseline.  bvhio
is pure Python (about 1,000 frames/s): it reads every frame, but world positions are computed
for the first BVHIO_WORLD_FRAMES only and the whole file's time is extrapolated from them
(`bvhio_world_frames` in a row says how many were timed).
"""

from __future__ import annotations

import importlib.util
import os
import statistics
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import Callable

import numpy as np

from animgan.adapters import bvh
from animgan.adapters.base import AdapterError
from animgan.formats import bvh as bvh_format
from animgan.ops import bvh_kinematics
from animgan.ops.clips import ClipError, take_to_clips
from animgan.ops.retarget import RetargetError
from animgan.pipeline.rows import clips_to_table
from animgan.schemas.shards import validate_table

REPO = Path(__file__).resolve().parents[1]
REPEATS = {True: 2, False: 3}  # best of N, by quick
QUICK_PER_CORPUS = 4  # evenly spaced files from each corpus with --quick
FULL_PER_CORPUS: int | None = None  # None: every file (the full run takes about 5 minutes)
BVHIO_WORLD_FRAMES = 300
AGREE_TOL = 0.01  # file units (cm or inches): float32 noise in bvhio is ~1e-4
COLUMNS = [
    "group",
    "frames",
    "animgan_e2e_fps",
    "animgan_parse_fps",
    "pybvh_fps",
    "pybvh_parse_fps",
    "bvhio_fps",
    "e2e_over_pybvh",
    "e2e_over_pybvh_parse",
    "e2e_over_bvhio",
]


def data_root() -> Path:
    """The shared data folder (same rule as tests/conftest.py)."""
    env = os.environ.get("ANIMGAN_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


def evenly_spaced(items: list, k: int | None) -> list:
    """k items spread over a sorted list (deterministic, covers every label range)."""
    if k is None or len(items) <= k:
        return list(items)
    idx = sorted(set(np.linspace(0, len(items) - 1, k).round().astype(int).tolist()))
    return [items[i] for i in idx]


def select_files(root: Path, quick: bool) -> list[tuple[str, Path, int]]:
    """(group, path, files in the group) for every BVH in bvh/ and a subset of corpora/*/."""
    out = []
    loose = sorted((root / "bvh").glob("*.bvh"))
    out += [("bvh", p, len(loose)) for p in loose]
    for folder in sorted(p for p in (root / "corpora").glob("*") if p.is_dir()):
        files = sorted(folder.glob("*.bvh"))
        picked = evenly_spaced(files, QUICK_PER_CORPUS if quick else FULL_PER_CORPUS)
        out += [(folder.name, p, len(files)) for p in picked]
    return out


def have(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def best_time(fn: Callable[[], object], repeats: int) -> tuple[float, float, object]:
    """Best wall time (perf_counter), best CPU time of this process (process_time: much less
    disturbed when other jobs share the cores) and the last result."""
    best, best_cpu, result = float("inf"), float("inf"), None
    for _ in range(max(1, repeats)):
        c0, t0 = time.process_time(), time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu, result


def _reason(e: BaseException, path: Path) -> str:
    """An exception as a one-line reason, without the (long) path; the most specific clause of a
    chained message ("Could not read ... in file X: <why>") comes first."""
    msg = str(e).replace(str(path), path.name).replace("\n", " ")
    if isinstance(e, AdapterError):
        return msg.split(": ", 1)[-1]
    head, _, why = msg.rpartition(": ")
    return f"{why} [{type(e).__name__}: {head}]" if head else f"{type(e).__name__}: {msg}"


# ---------------------------------------------------------------------------------- the paths
def animgan_e2e(path: Path) -> tuple[int, int]:
    """Source frames and validated rows, the way pipeline.ingest.process_input makes them."""
    clips, frames = [], 0
    for take in bvh.read_takes(path):
        frames += len(take.times)
        clips += take_to_clips(take)
    table = clips_to_table(clips)
    problems = validate_table(table)
    if problems:
        raise AdapterError(path, f"output fails validation: {problems[0]}")
    return frames, table.num_rows


def animgan_parse(path: Path) -> tuple[bvh_format.Bvh, np.ndarray]:
    parsed = bvh.read(path)
    pos, _ = bvh_kinematics.world(parsed)
    return parsed, pos


def pybvh_read(path: Path):
    import pybvh

    return pybvh.read_bvh_file(path, world_up="+y", warn_on_world_up_disagreement=False)


def pybvh_positions(path: Path) -> np.ndarray:
    return pybvh_read(path).node_positions()


def bvhio_positions(path: Path, max_frames: int) -> tuple[float, float, float, float, int, int, np.ndarray]:
    """(read s, read CPU s, world s for k frames, world CPU s, k, frames, positions (k, joints, 3)).
    bvhio has no array API: world positions are read joint by joint, frame by frame."""
    import bvhio

    c0, t0 = time.process_time(), time.perf_counter()
    root = bvhio.readAsHierarchy(str(path))
    t_read, c_read = time.perf_counter() - t0, time.process_time() - c0
    layout = [j for j, _, _ in root.layout()]
    frames = len(root.Keyframes)
    k = min(frames, max_frames)
    out = np.empty((k, len(layout), 3))
    c0, t0 = time.process_time(), time.perf_counter()
    for f in range(k):
        root.loadPose(f, recursive=True)
        for i, joint in enumerate(layout):
            out[f, i] = tuple(joint.PositionWorld)
    return t_read, c_read, time.perf_counter() - t0, time.process_time() - c0, k, frames, out


# ------------------------------------------------------------------------------------ per file
def bench_file(path: Path, group: str, group_files: int, repeats: int, bvhio_frames: int) -> dict:
    row: dict = {
        "case": path.name,
        "group": group,
        "group_files": group_files,
        "path": str(path),
        "frames": None,
        "clips": None,
    }
    try:
        t, c, (parsed, pos) = best_time(lambda: animgan_parse(path), repeats)
        row["frames"] = int(pos.shape[0])
        row.update(animgan_parse_s=t, animgan_parse_cpu_s=c, animgan_parse_fps=pos.shape[0] / t)
    except Exception as e:  # AdapterError is a refusal; anything else a bug to report
        parsed = pos = None
        row.update(animgan_parse_fps=None, animgan_parse_error=_reason(e, path))
    try:
        t, c, (frames, rows) = best_time(lambda: animgan_e2e(path), repeats)
        row.update(animgan_e2e_s=t, animgan_e2e_cpu_s=c, animgan_e2e_fps=frames / t, clips=rows)
        row["frames"] = row["frames"] or frames
    except (AdapterError, ClipError, RetargetError) as e:  # a refusal, reported like the build does
        row.update(animgan_e2e_fps=None, animgan_e2e_error=_reason(e, path))
    except Exception as e:  # a bug: recorded against the file, the run goes on
        row.update(animgan_e2e_fps=None, animgan_e2e_error=f"internal error {_reason(e, path)}")

    if not have("pybvh"):
        row.update(pybvh_fps=None, pybvh_error="pybvh not installed")
    else:
        try:
            pybvh_positions(path)  # a failure fails at once: no need to repeat it
            t, c, ppos = best_time(lambda: pybvh_positions(path), repeats)
            row.update(pybvh_s=t, pybvh_cpu_s=c, pybvh_fps=ppos.shape[0] / t)
            t, c, _ = best_time(lambda: pybvh_read(path), repeats)
            row.update(pybvh_parse_s=t, pybvh_parse_cpu_s=c, pybvh_parse_fps=ppos.shape[0] / t)
            if pos is not None and ppos.shape == pos.shape:
                row["pybvh_max_dev"] = float(np.abs(ppos - pos).max())  # same work, same answer?
        except Exception as e:  # pybvh raises ValueError, IndexError, ... per file
            row.update(pybvh_fps=None, pybvh_error=_reason(e, path))

    if not have("bvhio"):
        row.update(bvhio_fps=None, bvhio_error="bvhio not installed")
    else:
        try:
            t_read, c_read, t_world, c_world, k, frames, bpos = bvhio_positions(path, bvhio_frames)
            total = t_read + t_world * frames / max(k, 1)
            row.update(
                bvhio_s=total,
                bvhio_cpu_s=c_read + c_world * frames / max(k, 1),
                bvhio_fps=frames / total,
                bvhio_world_frames=k,
            )
            if parsed is not None:
                joints = [i for i, e in enumerate(parsed.is_end) if not e]
                if bpos.shape == pos[:k, joints].shape:
                    row["bvhio_max_dev"] = float(np.abs(bpos - pos[:k, joints]).max())
        except Exception as e:  # bvhio raises SyntaxError, ValueError, ... per file
            row.update(bvhio_fps=None, bvhio_error=_reason(e, path))

    e2e = row.get("animgan_e2e_fps")
    row["e2e_over_pybvh"] = e2e / row["pybvh_fps"] if e2e and row.get("pybvh_fps") else None
    row["e2e_over_pybvh_parse"] = e2e / row["pybvh_parse_fps"] if e2e and row.get("pybvh_parse_fps") else None
    row["e2e_over_bvhio"] = e2e / row["bvhio_fps"] if e2e and row.get("bvhio_fps") else None
    return row


def run(quick: bool, files: list[Path] | None = None) -> list[dict]:
    """One row per file.  `files` overrides the shared-data selection (tests use it)."""
    if files is not None:
        chosen = [(p.parent.name, Path(p), len(files)) for p in files]
    else:
        root = data_root()
        if not (root / "bvh").is_dir():
            raise FileNotFoundError(f"shared data not found at {root} (set ANIMGAN_SHARED_DATA)")
        chosen = select_files(root, quick)
    repeats = REPEATS[quick]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # library chatter (gimbal lock, up-axis guesses)
        if chosen:  # warm caches and lazy imports before timing
            bench_file(min((p for _, p, _ in chosen), key=lambda p: p.stat().st_size), "warm-up", 0, 1, 10)
        return [bench_file(p, g, n, repeats, BVHIO_WORLD_FRAMES) for g, p, n in chosen]


# ------------------------------------------------------------------------------------- summary
def throughput(rows: list[dict], key: str) -> dict:
    """Frame-weighted frames/s of one path over the rows where it worked, by wall and CPU time."""
    ok = [r for r in rows if r.get(key + "_fps")]
    frames = sum(r["frames"] for r in ok)
    wall, cpu = sum(r[key + "_s"] for r in ok), sum(r[key + "_cpu_s"] for r in ok)
    return {
        "fps": frames / wall if wall else None,
        "cpu_fps": frames / cpu if cpu else None,
        "files": len(ok),
        "frames": frames,
    }


def ratio_stats(rows: list[dict], other: str, clock: str = "s") -> dict:
    """animgan e2e against another path on the files where both worked, by wall ("s") or CPU
    ("cpu_s") seconds: the speed ratio other_seconds / e2e_seconds."""
    both = [r for r in rows if r.get("animgan_e2e_fps") and r.get(other + "_fps")]
    if not both:
        return {"files": 0}
    t_e2e = sum(r["animgan_e2e_" + clock] for r in both)
    t_other = sum(r[other + "_" + clock] for r in both)
    per_file = [r[other + "_" + clock] / r["animgan_e2e_" + clock] for r in both]
    return {
        "files": len(both),
        "frames": sum(r["frames"] for r in both),
        "frame_weighted": t_other / t_e2e,
        "min": min(per_file),
        "median": statistics.median(per_file),
        "max": max(per_file),
    }


def summarize(rows: list[dict]) -> dict:
    lines = []
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["group"], []).append(r)
    lines.append(
        "files: "
        + ", ".join(f"{g} {len(rs)} of {rs[0]['group_files']}" for g, rs in groups.items())
        + f"  (total {len(rows)} files, {sum(r['frames'] or 0 for r in rows):,} frames)"
    )
    totals = {}
    for key in ("animgan_e2e", "animgan_parse", "pybvh", "pybvh_parse", "bvhio"):
        t = totals[key] = throughput(rows, key)
        shown = f"{t['fps']:,.0f} frames/s (CPU time {t['cpu_fps']:,.0f})" if t["fps"] else "n/a"
        lines.append(f"total {key:14s} {shown:>36s} over {t['files']} files, {t['frames']:,} frames (frame-weighted)")
    ratios = {
        f"e2e_over_{lib}{tag}": ratio_stats(rows, lib, clock)
        for lib in ("pybvh", "pybvh_parse", "bvhio")
        for clock, tag in (("s", ""), ("cpu_s", "_cpu"))
    }
    for name, s in ratios.items():
        clock = "CPU time" if name.endswith("_cpu") else "wall time"
        if s["files"]:
            lines.append(
                f"ratio {name}: {s['frame_weighted']:.2f}x frame-weighted ({clock}) over {s['files']} "
                f"files (per file min {s['min']:.2f}, median {s['median']:.2f}, max {s['max']:.2f})"
            )
        elif not name.endswith("_cpu"):
            lines.append(f"ratio {name}: no file where both worked")
    lines.append(
        "bvhio: world positions timed on the first "
        f"{BVHIO_WORLD_FRAMES} frames of each file, the rest extrapolated (reading is timed in full)"
    )
    e2e_fail = [r for r in rows if not r.get("animgan_e2e_fps")]
    pybvh_fail = [r for r in rows if not r.get("pybvh_fps")]
    if e2e_fail:
        lines.append(
            f"animgan refused {len(e2e_fail)} file(s): "
            + "; ".join(f"{r['case']} ({r.get('animgan_e2e_error')})" for r in e2e_fail)
        )
    reasons = Counter(str(r.get("pybvh_error")).split(" [", 1)[0] for r in pybvh_fail)
    lines.append(
        f"pybvh failed on {len(pybvh_fail)} of {len(rows)} files"
        + "".join(f"\n  {n:4d} x {why}" for why, n in reasons.most_common())
    )
    comparable = [r for r in rows if r.get("animgan_e2e_fps") and r.get("pybvh_fps")]
    # The words are "pybvh at parsing alone"; earlier rounds read them as pybvh's parse
    # plus world positions (its "about 40,000 frames/s").  Both readings are checked.
    parse_misses = [r for r in comparable if r["animgan_e2e_s"] >= r.get("pybvh_parse_s", float("inf"))]
    misses = [r for r in comparable if r["animgan_e2e_fps"] <= r["pybvh_fps"]]
    met = bool(comparable) and not parse_misses
    met_positions = bool(comparable) and not misses
    lines.append(
        f"target: animgan end to end faster than pybvh, on every file where pybvh parses "
        f"({len(comparable)} files): against its parse alone {'MET' if met else 'NOT MET'}"
        + (f" (slower on {len(parse_misses)})" if parse_misses else "")
        + f"; against its parse + world positions {'MET' if met_positions else 'NOT MET'}"
        + (f" (slower on {len(misses)}:)" if misses else "")
    )
    lines += [
        f"  {r['case']}  e2e {r['animgan_e2e_fps']:,.0f} vs pybvh {r['pybvh_fps']:,.0f} frames/s "
        f"({r['animgan_e2e_fps'] / r['pybvh_fps']:.2f}x)"
        for r in misses
    ]
    cpu_misses = [r for r in comparable if r["animgan_e2e_cpu_s"] >= r["pybvh_cpu_s"]]
    if comparable:
        lines.append(
            f"target by CPU time, against parse + world positions: slower on {len(cpu_misses)} of "
            f"{len(comparable)} files"
        )
    for lib in ("pybvh", "bvhio"):  # same work, same answer? (bvhio computes in float32)
        checked = [r for r in rows if lib + "_max_dev" in r]
        if checked:
            off = [r for r in checked if r[lib + "_max_dev"] > AGREE_TOL]
            worst = max(checked, key=lambda r: r[lib + "_max_dev"])
            lines.append(
                f"check: {lib} world positions match animgan's within {AGREE_TOL:g} file units on "
                f"{len(checked) - len(off)} of {len(checked)} files"
                + (
                    f"; worst {worst['case']} ({worst[lib + '_max_dev']:.3g}), differing files by group: "
                    + ", ".join(f"{g} {n}" for g, n in Counter(r["group"] for r in off).items())
                    if off
                    else ""
                )
            )
    return {
        "lines": lines,
        "totals": totals,
        "ratios": ratios,
        "target_met": met,
        "target_met_vs_positions": met_positions,
        "target_misses": [r["case"] for r in parse_misses],
        "target_misses_vs_positions": [r["case"] for r in misses],
        "target_misses_vs_positions_cpu": [r["case"] for r in cpu_misses],
        "pybvh_failures": len(pybvh_fail),
        "pybvh_failure_reasons": dict(reasons),
    }
