"""`animgan build`: files -> adapters -> retargeting -> validated Parquet shards.

Each input is read on its own (`pipeline.ingest`, by the local pool of `pipeline.local_pool` or
on Ray, `pipeline.executors`) into a per-input part; the shards are then assembled here in a
fixed order, so a killed build resumes where it stopped and the output does not depend on the
worker count or the executor.  Near-duplicates are linked and splits assigned over the whole
build (`pipeline.row_plan`) before the shards, the manifest and the report are written.

One build at a time holds OUT (pipeline.outlock).  Stage outputs (OUT/augmented/, ...) record
the ingest shard set they were made from; a build whose ingest set changed removes those that no
longer match (`drop_stale_stages`), and readers refuse a stale one (`schemas.manifest.check_stage`).

A label map (`label_map`: --label-map, pipeline.label_map.LabelMap) renames labels and styles as the
shards are assembled; the manifest records it (`label_map`), and the stages read the renamed
shards.  With `progress`, each phase says on stderr when it starts (beside the ingest bar).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path

from animgan.adapters.base import adapters, companions_of, honoured_options, printable
from animgan.core import skeleton as sk
from animgan.core.files import atomic_write_json
from animgan.pipeline import hub, outdir, outlock, pair_cache, shard_cache, splits
from animgan.pipeline.assembly import assemble
from animgan.pipeline.ingest import (
    PIPELINE_VERSION,
    InputResult,
    Settings,
    cached_results,
    resolve_dependencies,
)
from animgan.pipeline.inputs import list_inputs
from animgan.pipeline.label_map import LabelMap, label_map_of, read_label_map
from animgan.pipeline.local_pool import BuildInterrupted, kept_workers, run_inputs
from animgan.pipeline.parts import PART_SUFFIX, PARTS
from animgan.pipeline.row_plan import mark_duplicates, plan_rows
from animgan.pipeline.shardio import remove_unlisted
from animgan.pipeline.statistics import FeatureStats
from animgan.pipeline.timings import read_timings
from animgan.schemas import manifest as mf
from animgan.schemas.shards import SCHEMA_VERSION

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
    into: Path | None = None,
    allow_foreign: bool = False,
    follow_links: bool = False,
    label_map: LabelMap | dict | str | Path | None = None,
) -> dict:
    """Build (or resume, or update) the data set in `out`.  Returns the manifest.

    `out` must be a folder this build may own (pipeline.outdir.claim: new, empty, built before,
    or `allow_foreign`).  The data set is written as a new generation of `out`, published when
    the build ends (`into`: a staging generation the caller opened with outdir.begin and will
    publish itself, after the stages).  One build at a time per `out` (pipeline.outlock:
    another raises OutBusy, or is waited for with `wait_lock`; `lock=False`: the caller holds it).  `executor="ray"` runs the per-input work as Ray tasks (`address` of an existing
    cluster, or a local Ray instance); everything else, and the output, is the same as a local
    build.  `timeout_s` limits each input of a local build (None: by its size, see input_timeout;
    0: none), `max_memory_mb` its memory (None: by its size, see memory_limit; 0: none).
    `split_by` is the split rule (pipeline.splits.RULES); near-duplicate clips across inputs are
    kept once unless `keep_duplicates` (pipeline.duplicates).  A link in an input folder that
    leaves its root is reported, not read, unless `follow_links`; one into `out` never is.
    `label_map` renames labels and styles in every clip written: a LabelMap, its JSON form
    ({"label": {old: new}, "style": {old: new}}) or a JSON file (label_map.LabelMapError when it is
    not one, before anything is written)."""
    out = Path(out)
    label_map = _label_map(label_map)
    if split_by not in splits.RULES:
        raise ValueError(f"split rule {split_by!r} is not one of {', '.join(splits.RULES)}")
    if into is None:
        outdir.claim(out, paths, allow_foreign)
    # lock=False: the caller holds OUT's lock (the CLI, across ingest and stages)
    with outlock.hold(out, wait=wait_lock) if lock else contextlib.nullcontext():
        with outdir.updating(out) if into is None else contextlib.nullcontext(into) as gen:
            return _build_locked(
                paths,
                out,
                follow_links,
                gen,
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
                label_map,
            )


def _label_map(given: LabelMap | dict | str | Path | None) -> LabelMap:
    if isinstance(given, LabelMap):
        return given
    if isinstance(given, dict):
        return label_map_of(given)
    return read_label_map(given) if given is not None else LabelMap()


def _say(progress: bool, line: str) -> None:
    """A phase that may take a while, said as it starts (stderr, where the bars go)."""
    if progress:
        print(line, file=sys.stderr, flush=True)


def _found(files: list, refused: list, todo: list) -> str:
    cached = len(files) - len(todo)
    line = f"found {len(files)} input(s)" + (f" ({len(refused)} more refused)" if refused else "")
    if cached:
        return f"{line}: {cached} unchanged since the last build (their parts are reused), {len(todo)} to read"
    return f"{line} to read"


def _build_locked(
    paths: list[str | Path],
    root: Path,
    follow_links: bool,
    out: Path,
    settings: Settings,
    workers: int | None,
    shard_rows: int,
    progress: bool,
    executor: str,
    address: str | None,
    timeout_s: float | None,
    max_memory_mb: float | None,
    split_by: str,
    keep_duplicates: bool,
    label_map: LabelMap,
) -> dict:
    """The build into `out`, a staging generation (its .parts is OUT's cache, linked)."""
    (out / PARTS).mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    files, ignored, refused = list_inputs(paths, out=root, follow_links=follow_links)
    settings = dataclasses.replace(resolve_dependencies(settings, files), roots=[str(p) for p in paths])
    workers = workers if workers is not None else min(os.cpu_count() or 1, 8)
    # inputs whose parts are cached and intact need no worker: a no-op rebuild starts no pool
    known = cached_results(files, settings, out / PARTS)
    todo = [f for f, r in zip(files, known) if r is None]
    _say(progress, _found(files, refused, todo))
    # the local pool, once started for the inputs, also runs the near-duplicate check's pieces
    with kept_workers(workers if executor == "local" else 0) as pool:
        try:
            if executor == "ray":
                from animgan.pipeline.executors import run_inputs_ray

                read = run_inputs_ray(todo, settings, out / PARTS, address=address, progress=progress)
            elif executor == "local":
                read = run_inputs(
                    todo, settings, out / PARTS, workers, progress, timeout_s, max_memory_mb=max_memory_mb, keep=pool
                )
            else:
                raise ValueError(f"unknown executor {executor!r} (local or ray)")
        except BuildInterrupted as e:
            raise BuildInterrupted(e.done + len(files) - len(todo), len(files)) from None
        except KeyboardInterrupt:  # Ray's: its tasks are gone with it; finished parts are kept
            raise BuildInterrupted(len(files) - len(todo), len(files)) from None
        t_read = time.time()
        fresh = iter(read)
        results = refused + [r if r is not None else next(fresh) for r in known]
        ignored, companions = _split_companions(ignored, results)
        mark_duplicates(results)
        clips = sum(r.clips for r in results if r.status == "ok")
        _say(progress, f"row planning: near-duplicates and splits of {clips} clip(s)")
        plan = plan_rows(out, results, split_by, keep_duplicates, pool if pool.running else None)
        for r in results:
            r.plan = None  # planned: not held through assembly
        t_plan = time.time()
        stats = FeatureStats(settings.fps)
        _say(progress, f"assembly: {clips - len(plan.dropped)} clip(s) into shards")
        done = assemble(out, results, settings.fps, shard_rows, plan, stats, pool if pool.running else None, label_map)
        shards = done.shards
    t_assemble = time.time()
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
        # the renames every clip's label and style went through (None: the sources' own names)
        mf.LABEL_MAP: label_map.record(done.renamed) if label_map else None,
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
        # what this build took from an earlier one instead of making it again
        "reused": {
            "inputs_unchanged": len(files) - len(todo),
            "inputs_read": len(todo),
            "shards": done.reused,
        },
        "label_map_unmatched": label_map.unmatched(done.renamed),
        "timings": {
            # wall seconds of the build's phases, in this process
            "build": {
                "inputs (listing, cache lookup, reading)": round(t_read - t0, 3),
                "row planning (near-duplicates, splits)": round(t_plan - t_read, 3),
                "assembly (shards, statistics)": round(t_assemble - t_plan, 3),
            },
            "per_input": read_timings(results),
        },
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
    keep = {f"{r.part}{PART_SUFFIX}" for r in results if r.part} | {pair_cache.NAME, shard_cache.NAME}
    for f in (out / PARTS).iterdir():
        # other inputs' parts, temporaries, and records of older layouts (.json); nothing else
        if f.name not in keep and f.name.endswith((PART_SUFFIX, ".tmp", ".json")):
            f.unlink(missing_ok=True)
    for f in out.glob(".*.tmp"):  # a manifest or report write cut short by a kill
        f.unlink(missing_ok=True)
