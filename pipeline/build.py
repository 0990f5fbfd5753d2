"""`animgan build`: files -> adapters -> retargeting -> validated Parquet shards.

Each input is processed on its own (a local process pool by default) into a per-input part in
OUT/.parts/, named by the input's SHA-256 and the build settings and written atomically; the
shards are then assembled in a fixed order.  So a killed build resumes where it stopped, an
unchanged input is never processed twice, and the output does not depend on the worker count.

The pool (pebble's) gives each input a time limit and its own fate: an input whose reader hangs
past the limit, or whose worker dies (a native crash, an out-of-memory kill), is reported against
that file and the build goes on.  A dead worker's input is tried once more before it is reported,
since a kill may have come from memory the other workers held.
"""
from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import signal
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, wait
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from pebble import ProcessExpired, ProcessPool
from animgan.adapters.base import AdapterError, adapter_for, sha256_file, why_unread
from animgan.core.motion import Clip
from animgan.ops import clips as clipops
from animgan.ops.retarget import RetargetError
from animgan.pipeline.rows import clips_to_table
from animgan.pipeline.shardio import ShardWriter, remove_unlisted
from animgan.schemas import manifest as mf
from animgan.schemas.shards import SCHEMA_VERSION, validate_table

PARTS = ".parts"
# Per-input time limit unless --timeout sets one: generous, so only a hang reaches it (a long
# video on the CPU reads at ~30 frames/s: 10 min + 20 s per MB covers an hour of 1080p).
TIMEOUT_BASE_S = 600.0
TIMEOUT_PER_MB_S = 20.0
CRASH_RETRIES = 1
DEFAULT_SHARD_ROWS = 256          # <= 256 x 300 frames x 150 floats: about 45 MB a shard
PIPELINE_VERSION = "3"            # bump when the output of the same input changes (3: foot pitch)


@dataclass
class Settings:
    unit: str | None = None
    up: str | None = None
    joint_map: str | None = None
    max_frames: int = clipops.MAX_FRAMES
    lifter: str | None = None            # 2D -> 3D lifting model for 2D keypoint files

    def key(self) -> str:
        blob = json.dumps({**asdict(self), "v": PIPELINE_VERSION}, sort_keys=True)
        for f in (self.joint_map, self.lifter):
            if f:
                blob += sha256_file(f)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]


@dataclass
class InputResult:
    path: str
    sha256: str
    adapter: str
    status: str                      # "ok", "failed"
    clips: int = 0
    frames: int = 0
    source_frames: int = 0
    error: str | None = None
    warnings: list[str] = field(default_factory=list)


def list_inputs(paths: Iterable[str | Path]) -> tuple[list[Path], list[Path]]:
    """The inputs (unique, in order) and the files found in folders that no adapter reads.

    A file named on its own is always an input, so one no adapter reads is a failure with its
    reason; a folder's other files (READMEs, description tables beside the takes) are only
    listed as ignored."""
    found, ignored = [], []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            files = sorted(f for f in p.rglob("*") if f.is_file() and not any(
                part.startswith(".") for part in f.relative_to(p).parts))
            for f in files:
                (found if adapter_for(f) else ignored).append(f)
        elif p.is_file():
            found.append(p)
        else:
            raise FileNotFoundError(f"{p}: no such file or folder")
    seen, unique = set(), []
    for f in found:
        key = str(f.resolve())
        if key not in seen:
            seen.add(key)
            unique.append(f)
    return unique, ignored


def process_input(path: str, settings: Settings, parts_dir: str) -> InputResult:
    """Read one input into its part file (or an error record).  Runs in a worker process."""
    path_p = Path(path)
    adapter = adapter_for(path_p)
    name = adapter.name if adapter else "?"
    try:
        sha = adapter.fingerprint(path_p) if adapter is not None and adapter.fingerprint else sha256_file(path_p)
    except OSError as e:
        return InputResult(path, "", name, "failed", error=f"{path}: cannot read: {e}")
    part = Path(parts_dir) / f"{sha}-{settings.key()}.parquet"
    record = part.with_suffix(".json")
    if part.is_file() and record.is_file():
        try:
            return InputResult(**{**json.loads(record.read_text()), "path": path})
        except (json.JSONDecodeError, TypeError):
            pass  # a damaged record: redo the input
    result = InputResult(path, sha, name, "ok")
    try:
        if adapter is None:
            raise AdapterError(path, why_unread(path_p))
        clips: list[Clip] = []
        options = {"unit": settings.unit, "up": settings.up, "joint_map": settings.joint_map}
        if settings.lifter:
            options["lifter"] = settings.lifter
        for take in adapter.read(path_p, **options):
            result.source_frames += len(take.times)
            result.warnings += take.warnings
            try:
                clips += clipops.take_to_clips(take, max_frames=settings.max_frames)
            except (clipops.ClipError, RetargetError) as e:
                raise AdapterError(path, f"track {take.provenance.track}: {e}") from None
        table = clips_to_table(clips)
        problems = validate_table(table)
        if problems:
            raise AdapterError(path, f"output fails validation: {problems[0]}")
        result.clips = table.num_rows
        result.frames = int(sum(c.n_frames for c in clips))
        buf = pa.BufferOutputStream()
        pq.write_table(table, buf, compression="zstd")
        mf.atomic_write_bytes(part, buf.getvalue().to_pybytes())
    except AdapterError as e:
        result.status, result.error = "failed", str(e)
    except MemoryError:
        result.status, result.error = "failed", f"{path}: out of memory reading this file"
    except Exception as e:  # a bug must not stop the build: report it against the file
        result.status = "failed"
        result.error = f"{path}: internal error {type(e).__name__}: {e}"
        result.warnings.append(traceback.format_exc(limit=3))
    if result.status == "ok" or (result.error and "internal error" not in result.error):
        mf.atomic_write_json(record, {k: v for k, v in asdict(result).items() if k != "path"})
    return result


def _progress(it, total, desc, enabled):
    if not enabled:
        return it
    from tqdm import tqdm
    return tqdm(it, total=total, desc=desc, unit="file")


def input_timeout(path: str, timeout_s: float | None) -> float | None:
    """The time limit of one input: `timeout_s` if given (0: none), else by its size."""
    if timeout_s is not None:
        return float(timeout_s) or None
    try:
        mb = os.path.getsize(path) / 2**20
    except OSError:
        mb = 0.0
    return TIMEOUT_BASE_S + TIMEOUT_PER_MB_S * mb


def _lost(path: str, why: str) -> InputResult:
    """An input whose worker gave no result: a failure against the file (not cached in the parts,
    so the next build tries it again, perhaps with a longer --timeout)."""
    adapter = adapter_for(Path(path))
    return InputResult(path, "", adapter.name if adapter else "?", "failed", error=f"{path}: {why}")


def _death(e: ProcessExpired) -> str:
    code = getattr(e, "exitcode", None)
    if isinstance(code, int) and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        how = f"killed by {name}" + (" (out of memory?)" if -code == signal.SIGKILL else "")
    else:
        how = f"exit code {code}"
    return (f"the worker reading this file died ({how}), {CRASH_RETRIES + 1} times; a native crash in a "
            "reader, or memory")


def run_inputs(files: list[Path], settings: Settings, parts_dir: Path, workers: int,
               progress: bool, timeout_s: float | None = None,
               work: Callable[[str, Settings, str], InputResult] = process_input) -> list[InputResult]:
    """Every input through `work` (process_input), in worker processes (`workers` = 0: in this
    process, for debugging: no time limit and no crash isolation).  Results in input order."""
    args = [str(f) for f in files]
    if not args:
        return []
    if workers <= 0:
        it: Iterator[InputResult] = (work(a, settings, str(parts_dir)) for a in args)
        return list(_progress(it, len(args), "ingest", progress))
    # forkserver, not fork: forking a process that runs threads (Ray, onnxruntime, torch) can
    # leave a child holding a dead thread's lock; the workers then die (seen with Ray).
    ctx = multiprocessing.get_context("forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn")
    results: list[InputResult | None] = [None] * len(args)
    bar = _progress(None, len(args), "ingest", progress) if progress else None
    with ProcessPool(max_workers=min(workers, len(args)), context=ctx) as pool:
        def submit(k: int, attempt: int) -> tuple[Future, tuple[int, int]]:
            limit = input_timeout(args[k], timeout_s)
            return pool.schedule(work, args=(args[k], settings, str(parts_dir)), timeout=limit), (k, attempt)
        pending = dict(submit(k, 0) for k in range(len(args)))
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                k, attempt = pending.pop(fut)
                try:
                    results[k] = fut.result()
                except FutureTimeout:
                    limit = input_timeout(args[k], timeout_s)
                    results[k] = _lost(args[k], f"no result after {limit:.0f} s: the reader hung or is too "
                                                "slow (--timeout sets the limit per input)")
                except ProcessExpired as e:
                    if attempt < CRASH_RETRIES:
                        nf, key = submit(k, attempt + 1)
                        pending[nf] = key
                        continue
                    results[k] = _lost(args[k], _death(e))
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    return results  # type: ignore[return-value]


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


def assemble(out: Path, results: list[InputResult], settings: Settings, shard_rows: int) -> list[dict]:
    """Stream the parts, in input order, into shards of at most `shard_rows` rows."""
    writer = ShardWriter(out, shard_rows)
    for r in results:
        if r.status == "ok" and r.clips:
            writer.add(pq.read_table(out / PARTS / f"{r.sha256}-{settings.key()}.parquet"))
    return writer.close()


def build(paths: list[str | Path], out: str | Path, settings: Settings | None = None,
          workers: int | None = None, shard_rows: int = DEFAULT_SHARD_ROWS,
          progress: bool = True, executor: str = "local", address: str | None = None,
          timeout_s: float | None = None) -> dict:
    """Build (or resume, or update) the data set in `out`.  Returns the manifest.

    `executor="ray"` runs the per-input work as Ray tasks (`address` of an existing cluster, or a
    local Ray instance); everything else, and the output, is the same as a local build.
    `timeout_s` limits each input of a local build (None: by its size, see input_timeout; 0: none)."""
    settings = settings or Settings()
    out = Path(out)
    (out / PARTS).mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    files, ignored = list_inputs(paths)
    workers = workers if workers is not None else min(os.cpu_count() or 1, 8)
    if executor == "ray":
        from animgan.pipeline.executors import run_inputs_ray
        results = run_inputs_ray(files, settings, out / PARTS, address=address, progress=progress)
    elif executor == "local":
        results = run_inputs(files, settings, out / PARTS, workers, progress, timeout_s)
    else:
        raise ValueError(f"unknown executor {executor!r} (local or ray)")
    _mark_duplicates(results)
    shards = assemble(out, results, settings, shard_rows)
    failures = [{"path": r.path, "reason": r.error} for r in results if r.status == "failed"]
    duplicates = [{"path": r.path, "reason": r.error} for r in results if r.status == "duplicate"]
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "pipeline_version": PIPELINE_VERSION,
        "created_unix": round(time.time(), 3),
        "settings": {**asdict(settings), "shard_rows": shard_rows, "key": settings.key()},
        "shards": shards,
        "totals": {"inputs": len(results), "ok": sum(r.status == "ok" for r in results),
                   "failed": len(failures), "duplicates": len(duplicates),
                   "clips": sum(s["rows"] for s in shards),
                   "frames": sum(r.frames for r in results if r.status == "ok"),
                   "ignored_files": len(ignored)},
        "inputs": [{"path": r.path, "sha256": r.sha256, "adapter": r.adapter, "status": r.status,
                    "clips": r.clips, "source_frames": r.source_frames, "error": r.error}
                   for r in results],
    }
    report = {"failures": failures, "duplicates": duplicates, "ignored": [str(p) for p in ignored],
              "warnings": {r.path: r.warnings for r in results if r.warnings},
              "seconds": round(time.time() - t0, 3)}
    mf.atomic_write_json(out / mf.REPORT, report)
    mf.atomic_write_json(out / mf.MANIFEST, manifest)
    _remove_unlisted(out, shards, results, settings)
    return manifest


def _remove_unlisted(out: Path, shards: list[dict], results: list[InputResult], settings: Settings) -> None:
    """After the manifest is in place: drop shards and parts it no longer refers to."""
    remove_unlisted(out, shards)
    live = {f"{r.sha256}-{settings.key()}" for r in results}
    for f in (out / PARTS).glob("*"):
        stem = f.name.split(".")[0]
        if stem not in live:
            f.unlink(missing_ok=True)
    for f in out.glob(".*.tmp"):   # a manifest or report write cut short by a kill
        f.unlink(missing_ok=True)
