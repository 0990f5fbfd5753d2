"""`animgan build`: files -> adapters -> retargeting -> validated Parquet shards.

Each input is read on its own (`pipeline.ingest`, by the local pool of `pipeline.local_pool` or
on Ray, `pipeline.executors`) into a per-input part; the shards are then assembled here in a
fixed order, so a killed build resumes where it stopped and the output does not depend on the
worker count or the executor.  Near-duplicates are linked and splits assigned over the whole
build (`plan_rows`) before the shards, the manifest and the report are written.

One build at a time holds OUT (pipeline.outlock).  Stage outputs (OUT/augmented/, ...) record
the ingest shard set they were made from; a build whose ingest set changed removes those that no
longer match (`drop_stale_stages`), and readers refuse a stale one (`schemas.manifest.check_stage`).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import shutil
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from animgan.adapters.base import adapters, companions_of, honoured_options, printable
from animgan.core import skeleton as sk
from animgan.core.files import atomic_write_json
from animgan.pipeline import duplicates, hub, outlock, splits
from animgan.pipeline.ingest import (
    PART_SUFFIX,
    PARTS,
    PIPELINE_VERSION,
    InputResult,
    Settings,
    cached_result,
    list_inputs,
    resolve_dependencies,
)
from animgan.pipeline.local_pool import BuildInterrupted, run_inputs
from animgan.pipeline.rows import frames_flat
from animgan.pipeline.shardio import ShardWriter, remove_unlisted
from animgan.pipeline.statistics import FeatureStats
from animgan.schemas import manifest as mf
from animgan.schemas.shards import SCHEMA_VERSION, SPLITS

DEFAULT_SHARD_ROWS = 256  # <= 256 x 300 frames x 150 floats: about 45 MB a shard


def _split_companions(ignored: list[Path], results: list[InputResult]) -> tuple[list[Path], int]:
    """The ignored files less the inputs' declared companions (sidecars read with a take are not
    'left out'), and how many companions were found."""
    if not ignored:
        return ignored, 0
    known = adapters()
    comp = {
        os.path.realpath(c)
        for r in results
        if r.adapter in known
        for c in companions_of(known[r.adapter], Path(r.path))
    }
    rest = [p for p in ignored if os.path.realpath(p) not in comp]
    return rest, len(ignored) - len(rest)


def _mark_duplicates(results: list[InputResult]) -> None:
    """Byte-identical inputs are one take: the first (in path order) is used, the rest reported."""
    first: dict[str, str] = {}
    for r in results:
        if r.status != "ok":
            continue
        if r.sha256 in first:
            r.status = "duplicate"
            r.error = f"{r.path}: same content as {first[r.sha256]}; its clips come from that file"
            r.clips = r.frames = 0
        else:
            first[r.sha256] = r.path


@dataclass
class RowPlan:
    """What the whole build decides about the rows of the parts, before any shard is written:
    each row's split (pipeline.splits: group-disjoint), and the near-duplicates left out."""

    split: list[str]
    dropped: set[int]
    near_duplicates: list[dict]
    linked: dict[int, str]  # kept near-duplicates (--keep-duplicates): row -> group_id
    summary: dict
    dropped_frames: int = 0


PLAN_COLUMNS = [
    "seq_id",
    "source",
    "dataset",
    "source_path",
    "source_sha256",
    "subject",
    "meta_json",
    "n_frames",
    "joint_positions",
    "root_position",
]


def plan_rows(
    out: Path, results: list[InputResult], rule: str = splits.DEFAULT_RULE, keep_duplicates: bool = False
) -> RowPlan:
    """Read the parts' grouping columns and fingerprints (in input order), find near-duplicates
    across inputs, and assign each group one split."""
    takes: list[splits.Take] = []
    prints: list[duplicates.Print] = []
    where: list[tuple[int, int]] = []  # global row -> (result index, row in its part)
    ids: list[str] = []
    for k, r in enumerate(results):
        if r.status != "ok" or not r.clips:
            continue
        t = part_table(out, r, columns=PLAN_COLUMNS)
        d = t.select(["source", "dataset", "source_path", "subject", "meta_json", "n_frames", "seq_id"]).to_pydict()
        jp, jps = frames_flat(t.column("joint_positions"), 63)
        root, rs = frames_flat(t.column("root_position"), 3)
        for i in range(t.num_rows):
            meta = splits.meta_of(d["meta_json"][i])
            takes.append(
                splits.take_of(d["source"][i], d["dataset"][i], d["source_path"][i], d["subject"][i], meta, rule)
            )
            prints.append(
                duplicates.Print(
                    len(where),
                    r.sha256,
                    d["n_frames"][i],
                    duplicates.fingerprint(jp[jps[i] : jps[i + 1]], root[rs[i] : rs[i + 1]]),
                    f"{d['source'][i]}\0{d['dataset'][i]}",
                )
            )
            where.append((k, i))
            ids.append(d["seq_id"][i])

    def load(row: int) -> tuple[np.ndarray, np.ndarray]:
        k, i = where[row]
        t = _plan_part(out, results[k].part, results[k].clips)
        jp, jps = frames_flat(t.column("joint_positions"), 63)
        root, rs = frames_flat(t.column("root_position"), 3)
        return jp[jps[i] : jps[i + 1]], root[rs[i] : rs[i + 1]]

    pairs = duplicates.find(prints, load)
    _plan_part.cache_clear()
    split, summary = splits.assign(takes, [(p["a"], p["b"]) for p in pairs])
    first = duplicates.first_of_sets(pairs)
    # Within one collection (same adapter and data set) a near-identical pair is as likely two
    # takes of one gesture by one performer (Bandai-Namco set 2's repeats: 0.5 cm apart) as one
    # take twice: both are kept, in one split group.  Across collections it is the same take
    # arriving twice, and the first is kept unless keep_duplicates.
    same = {row: prints[row].collection == prints[rep].collection for row, rep in first.items()}
    dropped = set() if keep_duplicates else {row for row in first if not same[row]}
    error = {(p["a"], p["b"]): p for p in pairs}
    found = []
    for row, rep in sorted(first.items()):
        p = error.get((rep, row)) or next(q for q in pairs if row in (q["a"], q["b"]))
        found.append(
            {
                "seq_id": ids[row],
                "path": results[where[row][0]].path,
                "same_as_seq_id": ids[rep],
                "same_as_path": results[where[rep][0]].path,
                "pose_error_cm": round(100 * p["pose_m"], 2),
                "root_error_cm": round(100 * p["root_m"], 2),
                "same_collection": same[row],
                "kept": row not in dropped,
                "split": split[row],
            }
        )
    summary["clips"] = dict(Counter(s for i, s in enumerate(split) if i not in dropped))  # as written
    summary = {
        "rule": rule,
        **summary,
        "near_duplicate_clips": len(first),
        "near_duplicates_kept": keep_duplicates,
        "near_duplicates_within_a_collection": sum(same.values()),
    }
    linked = {}
    if keep_duplicates:  # cross-collection copies kept: linked by group_id
        linked = {row: f"dup:{ids[rep]}" for row, rep in first.items() if not same[row]}
        linked.update({first[row]: f"dup:{ids[first[row]]}" for row in linked.copy()})
    return RowPlan(split, dropped, found, linked, summary, sum(prints[i].n_frames for i in dropped))


def _link_duplicates(t: pa.Table, rows: range, plan: RowPlan) -> pa.Table:
    """group_id "dup:<first seq_id of the set>" on kept near-duplicates, where the clip is not
    already in an interaction group (the people of one recording)."""
    at = t.schema.get_field_index("group_id")
    old = t.column("group_id").to_pylist()
    new = [plan.linked.get(i) if g is None else g for g, i in zip(old, rows)]
    return t.set_column(at, t.schema.field(at), pa.array(new, pa.string()))


@functools.lru_cache(maxsize=8)
def _plan_part(out: Path, part: str, clips: int) -> pa.Table:
    with pq.ParquetFile(out / PARTS / f"{part}{PART_SUFFIX}") as pf:
        return pf.read(columns=["joint_positions", "root_position"])


def part_table(out: Path, r: InputResult, columns: list[str] | None = None) -> pa.Table:
    """An input's cached clips, checked to be that input's (every row names its content hash)."""
    part = out / PARTS / f"{r.part}{PART_SUFFIX}"
    with pq.ParquetFile(part) as pf:  # no dataset layer (pandas)
        t = pf.read(columns=columns)
    if t.num_rows != r.clips or set(t.column("source_sha256").to_pylist()) - {r.sha256}:
        raise RuntimeError(
            f"{part}: does not hold the clips its record says ({r.path}); remove {out / PARTS} and rebuild"
        )
    return t


def assemble(
    out: Path,
    results: list[InputResult],
    settings: Settings,
    shard_rows: int,
    plan: RowPlan | None = None,
    stats: FeatureStats | None = None,
) -> list[dict]:
    """Stream the parts, in input order, into shards of at most `shard_rows` rows, with the
    plan's splits and without its dropped near-duplicates.  Each shard holds one split
    (`shards/<split>-NNNNN-<hash>.parquet`), so a split is a set of files: what Hugging Face
    `datasets` and any glob-based reader need (see pipeline.hub).  `stats` accumulates the train
    split's feature statistics."""
    plan = plan or plan_rows(out, results)
    writers = {s: ShardWriter(out, shard_rows, prefix=s, split=s, fps=settings.fps) for s in SPLITS}
    row = 0
    for r in results:
        if r.status == "ok" and r.clips:
            t = part_table(out, r)
            rows = range(row, row + t.num_rows)
            row += t.num_rows
            at = t.schema.get_field_index("split")
            t = t.set_column(at, t.schema.field(at), pa.array([plan.split[i] for i in rows], pa.string()))
            if any(i in plan.linked for i in rows):  # kept near-duplicates: linked by group_id
                t = _link_duplicates(t, rows, plan)
            for s, w in writers.items():
                keep = [j for j, i in enumerate(rows) if i not in plan.dropped and plan.split[i] == s]
                if keep:
                    part = t if len(keep) == t.num_rows else t.take(pa.array(keep, pa.int64()))
                    w.add(part)
                    if stats is not None and s == "train":
                        stats.add(part)
    return [entry for w in writers.values() for entry in w.close()]


def build(
    paths: list[str | Path],
    out: str | Path,
    settings: Settings | None = None,
    workers: int | None = None,
    shard_rows: int = DEFAULT_SHARD_ROWS,
    progress: bool = True,
    executor: str = "local",
    address: str | None = None,
    timeout_s: float | None = None,
    max_memory_mb: float | None = None,
    wait_lock: bool = False,
    lock: bool = True,
    split_by: str = splits.DEFAULT_RULE,
    keep_duplicates: bool = False,
) -> dict:
    """Build (or resume, or update) the data set in `out`.  Returns the manifest.

    One build at a time per `out` (pipeline.outlock: another raises OutBusy, or is waited for
    with `wait_lock`; `lock=False`: the caller holds it).  `executor="ray"` runs the per-input work as Ray tasks (`address` of an existing
    cluster, or a local Ray instance); everything else, and the output, is the same as a local
    build.  `timeout_s` limits each input of a local build (None: by its size, see input_timeout;
    0: none), `max_memory_mb` its memory (None: by its size, see memory_limit; 0: none).
    `split_by` is the split rule (pipeline.splits.RULES); near-duplicate clips across inputs are
    kept once unless `keep_duplicates` (pipeline.duplicates)."""
    out = Path(out)
    if split_by not in splits.RULES:
        raise ValueError(f"split rule {split_by!r} is not one of {', '.join(splits.RULES)}")
    outlock.prepare(out)
    args = (
        paths,
        out,
        settings or Settings(),
        workers,
        shard_rows,
        progress,
        executor,
        address,
        timeout_s,
        max_memory_mb,
        split_by,
        keep_duplicates,
    )
    if not lock:  # the caller holds OUT's lock (the CLI, across ingest and stages)
        return _build_locked(*args)
    with outlock.hold(out, wait=wait_lock):
        return _build_locked(*args)


def _build_locked(
    paths,
    out: Path,
    settings: Settings,
    workers,
    shard_rows,
    progress,
    executor,
    address,
    timeout_s,
    max_memory_mb,
    split_by,
    keep_duplicates,
) -> dict:
    (out / PARTS).mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    files, ignored, refused = list_inputs(paths)
    settings = dataclasses.replace(resolve_dependencies(settings, files), roots=[str(p) for p in paths])
    workers = workers if workers is not None else min(os.cpu_count() or 1, 8)
    # inputs whose parts are cached and intact need no worker: a no-op rebuild starts no pool
    known = [cached_result(f, settings, out / PARTS) for f in files]
    todo = [f for f, r in zip(files, known) if r is None]
    try:
        if executor == "ray":
            from animgan.pipeline.executors import run_inputs_ray

            read = run_inputs_ray(todo, settings, out / PARTS, address=address, progress=progress)
        elif executor == "local":
            read = run_inputs(todo, settings, out / PARTS, workers, progress, timeout_s, max_memory_mb=max_memory_mb)
        else:
            raise ValueError(f"unknown executor {executor!r} (local or ray)")
    except BuildInterrupted as e:
        raise BuildInterrupted(e.done + len(files) - len(todo), len(files)) from None
    except KeyboardInterrupt:  # Ray's: its tasks are gone with it; finished parts are kept
        raise BuildInterrupted(len(files) - len(todo), len(files)) from None
    fresh = iter(read)
    results = refused + [r if r is not None else next(fresh) for r in known]
    ignored, companions = _split_companions(ignored, results)
    _mark_duplicates(results)
    plan = plan_rows(out, results, split_by, keep_duplicates)
    stats = FeatureStats(settings.fps)
    shards = assemble(out, results, settings, shard_rows, plan, stats)
    failures = [{"path": r.path, "reason": r.error} for r in results if r.status == "failed"]
    byte_duplicates = [{"path": r.path, "reason": r.error} for r in results if r.status == "duplicate"]
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "pipeline_version": PIPELINE_VERSION,
        "created_unix": round(time.time(), 3),
        "settings": {**asdict(settings), "shard_rows": shard_rows, "key": settings.key()},
        "skeleton": sk.describe(settings.fps),
        "shards": shards,
        "totals": {
            "inputs": len(results),
            "ok": sum(r.status == "ok" for r in results),
            "failed": len(failures),
            "duplicates": len(byte_duplicates),
            "clips": sum(s["rows"] for s in shards),
            "frames": sum(r.frames for r in results if r.status == "ok") - plan.dropped_frames,
            "ignored_files": len(ignored),
            "companion_files": companions,
            "near_duplicates": len(plan.near_duplicates),
            "near_duplicates_dropped": len(plan.dropped),
        },
        "split": plan.summary,
        "statistics": stats.result(),
        "inputs": [
            {
                "path": r.path,
                "sha256": r.sha256,
                "adapter": r.adapter,
                "status": r.status,
                "clips": r.clips,
                "source_frames": r.source_frames,
                "error": r.error,
            }
            for r in results
        ],
    }
    report = {
        "failures": failures,
        "duplicates": byte_duplicates,
        "near_duplicates": plan.near_duplicates,
        "options_not_used": options_not_used(settings, results),
        "ignored": [printable(str(p)) for p in ignored],
        "warnings": {r.path: r.warnings for r in results if r.warnings},
        "seconds": round(time.time() - t0, 3),
    }
    atomic_write_json(out / mf.REPORT, report)
    atomic_write_json(out / mf.MANIFEST, manifest)
    drop_stale_stages(out, mf.ingest_id(manifest))
    hub.write_readme(out)
    _remove_unlisted(out, shards, results)
    return manifest


def options_not_used(settings: Settings, results: list[InputResult]) -> dict[str, list[str]]:
    """Each read option this build set -> the adapters of its inputs that do not take it (the
    option had no effect on their files)."""
    known = adapters()
    used = sorted({r.adapter for r in results if r.adapter in known})
    return {
        k: names
        for k, v in settings.options().items()
        if v and (names := [a for a in used if k not in honoured_options(known[a])])
    }


STAGE_DIRS = ("embedding", "augmented", "negatives", "main_joints")


def drop_stale_stages(out: Path, ingest: str) -> list[str]:
    """Remove stage outputs not made from this ingest set (a later stage run rebuilds them): the
    record a reader trusts goes first, so a kill midway leaves a folder no reader accepts.  A folder
    with no stage record is a user's own file (main-joint weights made elsewhere) and is kept."""
    dropped = []
    for name in STAGE_DIRS:
        folder = out / name
        recorded = (folder / mf.MANIFEST).is_file() or (folder / mf.STAGE_RECORD).is_file()
        if recorded and mf.stage_ingest(folder) != ingest:
            for rec in (mf.MANIFEST, mf.STAGE_RECORD):
                (folder / rec).unlink(missing_ok=True)
            shutil.rmtree(folder, ignore_errors=True)
            dropped.append(name)
    if dropped:
        (out / "stages.json").unlink(missing_ok=True)
    return dropped


def _remove_unlisted(out: Path, shards: list[dict], results: list[InputResult]) -> None:
    """After the manifest is in place: drop shards and parts it no longer refers to, and the
    temporaries of writers that are gone (this build holds OUT's lock, so no other build's)."""
    remove_unlisted(out, shards)
    live = {r.part for r in results if r.part}
    keep = {f"{s}{PART_SUFFIX}" for s in live} | {f"{s}.json" for s in live}
    for f in (out / PARTS).iterdir():
        if f.name not in keep:  # other inputs', temporaries, and parts of older layouts
            f.unlink(missing_ok=True)
    for f in out.glob(".*.tmp"):  # a manifest or report write cut short by a kill
        f.unlink(missing_ok=True)
