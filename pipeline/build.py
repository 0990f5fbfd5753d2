"""`animgan build`: files -> adapters -> retargeting -> validated Parquet shards.

Each input is processed on its own (a local process pool by default) into a per-input part in
OUT/.parts/, written atomically and named by the input's identity (its content, its path and the
companion files beside it, see `identify`) and the build settings (with the content of any model
its adapter uses); the shards are then assembled in a fixed order.  So a killed build resumes
where it stopped, an unchanged input is never processed twice, and the output does not depend on
the worker count.  An input is hashed before and after it is read, and a part is reused only when
its bytes hash to what its record says: a file rewritten during a build is refused, never cached.

One build at a time holds OUT (pipeline.outlock).  The pool (pebble's) gives each input a time
limit, a memory bound and its own fate: an input whose reader hangs past the limit, allocates
past its bound, or whose worker dies (a native crash, an out-of-memory kill), is reported against
that file and the build goes on.  A dead worker's input is tried once more before it is reported,
since a kill may have come from memory the other workers held.  Ctrl-C stops the build in order
(BuildInterrupted): queued inputs are cancelled, the parts already written are kept.

Stage outputs (OUT/augmented/, ...) record the ingest shard set they were made from; a build
whose ingest set changed removes those that no longer match (`drop_stale_stages`), and readers
refuse a stale one (`schemas.manifest.check_stage`).
"""
from __future__ import annotations

import dataclasses
import errno
import functools
import hashlib
import json
import multiprocessing
import os
import shutil
import signal
import stat
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, wait
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pebble import ProcessExpired, ProcessPool
from animgan.adapters.base import (Adapter, AdapterError, adapter_for, adapters, companions_of, file_version,
                                   honoured_options, is_file, memory_bound, printable, sha256_file, why_unread)
from animgan.core import skeleton as sk
from animgan.core.motion import Clip
from animgan.ops import clips as clipops
from animgan.ops import resample
from animgan.ops.retarget import RetargetError
from animgan.pipeline import duplicates, hub, outlock, splits
from animgan.pipeline.rows import clips_to_table, frames_flat
from animgan.pipeline.shardio import ShardWriter, remove_unlisted
from animgan.pipeline.statistics import FeatureStats
from animgan.schemas import manifest as mf
from animgan.schemas.shards import SCHEMA_VERSION, SPLITS, validate_table

PARTS = ".parts"
# A part is Parquet, but not named *.parquet: a recursive glob over OUT finds every clip once
# (in the shards), never again in the build's private cache.
PART_SUFFIX = ".part"
# Per-input time limit unless --timeout sets one: generous, so only a hang reaches it (a long
# video on the CPU reads at ~30 frames/s: 10 min + 20 s per MB covers an hour of 1080p).
TIMEOUT_BASE_S = 600.0
TIMEOUT_PER_MB_S = 20.0
CRASH_RETRIES = 1
DEFAULT_SHARD_ROWS = 256          # <= 256 x 300 frames x 150 floats: about 45 MB a shard
# bump when the output of the same input changes (3: foot pitch; 4: schema 2, `derived_from`)
PIPELINE_VERSION = "4"


@dataclass
class Settings:
    unit: str | None = None
    up: str | None = None
    joint_map: str | None = None
    max_frames: int = clipops.MAX_FRAMES
    fps: float = resample.TARGET_FPS      # the data set's rate (the method's 5 fps)
    lifter: str | None = None            # 2D -> 3D lifting model for 2D keypoint files
    body_model: str | None = None        # a user's SMPL-family model (.npz) for SMPL parameters
    # adapter -> [[path, sha256 or None, size, mtime_ns], ...] of the files it depends on beyond
    # its input (models found through options or the environment): see resolve_dependencies
    deps: dict[str, list] = field(default_factory=dict)
    # the input roots named on the command line: rows carry source_path relative to them
    roots: list[str] = field(default_factory=list)

    def key(self) -> str:
        """The settings every input shares (not the per-adapter dependencies, nor the roots: an
        input's own path is in its identity)."""
        blob = json.dumps({**{k: v for k, v in asdict(self).items() if k not in ("deps", "roots")},
                           "v": PIPELINE_VERSION}, sort_keys=True)
        for f in (self.joint_map, self.lifter):
            if f:
                blob += _sha256_of_version(f)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    def options(self) -> dict:
        """The read options every adapter is called with."""
        options = {"unit": self.unit, "up": self.up, "joint_map": self.joint_map}
        if self.lifter:
            options["lifter"] = self.lifter
        if self.body_model:
            options["body_model"] = self.body_model
        return options

    def key_for(self, adapter: Adapter | None) -> str:
        """The part key of one adapter's inputs: the shared settings and, by content, the files
        that adapter depends on (so retraining a model in place, or pointing $ANIMGAN_LIFTER
        elsewhere, rebuilds its clips and no other adapter's)."""
        deps = self.deps.get(adapter.name) if adapter is not None else None
        if adapter is not None and adapter.dependencies and deps is None:
            deps = dependency_stamps(adapter, self.options())
        if not deps:
            return self.key()
        blob = self.key() + json.dumps([[d[0], d[1]] for d in deps])
        return hashlib.sha256(blob.encode()).hexdigest()[:12]


def _sha256_of_version(path: str) -> str:
    """sha256_file, computed once per version (file_version) of the file: key() runs for every
    input, in the driver and in the workers, and a lifter is megabytes."""
    return _sha256_cached(os.path.realpath(path), file_version(os.stat(path)))


@functools.lru_cache(maxsize=32)
def _sha256_cached(path: str, version: tuple[int, ...]) -> str:
    return sha256_file(path)


def dependency_stamps(adapter: Adapter, options: dict, content: bool = True) -> list[list]:
    """[path, sha256 (None: absent, or not asked for), size, mtime_ns] of each file `adapter`
    depends on."""
    out = []
    for f in adapter.dependencies(options) if adapter.dependencies else []:
        try:
            st = os.stat(f)
            out.append([str(f), sha256_file(f) if content else None, st.st_size, st.st_mtime_ns])
        except OSError:
            out.append([str(f), None, None, None])
    return out


def resolve_dependencies(settings: Settings, files: list[Path]) -> Settings:
    """Settings with each used adapter's dependencies hashed once (the driver does it, not
    every worker for every input)."""
    used = {a.name: a for a in (adapter_for(f) for f in files) if a is not None and a.dependencies}
    deps = {name: dependency_stamps(a, settings.options()) for name, a in sorted(used.items())}
    return dataclasses.replace(settings, deps=deps)


@dataclass
class InputResult:
    path: str
    sha256: str
    adapter: str
    status: str                      # "ok", "failed", "duplicate"
    clips: int = 0
    frames: int = 0
    source_frames: int = 0
    error: str | None = None
    warnings: list[str] = field(default_factory=list)
    part: str | None = None          # the cached part's file stem under OUT/.parts/


def list_inputs(paths: Iterable[str | Path]) -> tuple[list[Path], list[Path], list[InputResult]]:
    """The inputs (unique, in order), the files found in folders that no adapter reads, and the
    paths named on the command line that cannot be inputs (missing, a FIFO...), as failures.

    A file named on its own is always an input, so one no adapter reads is a failure with its
    reason; a folder's other files (READMEs, description tables beside the takes) are only
    listed as ignored.  Symlinked subfolders are followed (each real folder once).  Nothing that
    is not a regular file is ever opened: opening a FIFO would block the build."""
    found, ignored, bad = [], [], []
    for p in paths:
        p = Path(p)
        try:
            st = os.stat(p)
        except OSError as e:
            bad.append(_refused(p, "no such file or folder" if e.errno == errno.ENOENT else f"cannot open: {e.strerror}"))
            continue
        if stat.S_ISDIR(st.st_mode):
            for f in _walk(p):
                (found if adapter_for(f) else ignored).append(f)
        elif stat.S_ISREG(st.st_mode):
            found.append(p)
        else:
            bad.append(_refused(p, f"not a regular file ({_file_kind(st.st_mode)}): only files and folders are read"))
    seen, unique = set(), []
    for f in found:
        key = os.path.realpath(f)
        if key not in seen:
            seen.add(key)
            unique.append(f)
    return unique, ignored, bad


def _walk(root: Path) -> Iterator[Path]:
    """The regular files under `root` in sorted order, hidden names skipped, symlinked folders
    followed once each (a link cycle ends where a real folder repeats)."""
    seen: set[tuple[int, int]] = set()
    out: list[Path] = []
    for folder, dirs, names in os.walk(root, followlinks=True):
        try:
            st = os.stat(folder)
        except OSError:
            dirs[:] = []
            continue
        if (st.st_dev, st.st_ino) in seen:
            dirs[:] = []
            continue
        seen.add((st.st_dev, st.st_ino))
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for n in names:
            if n.startswith("."):
                continue
            f = Path(folder) / n
            try:
                if stat.S_ISREG(os.stat(f).st_mode):
                    out.append(f)
            except OSError:
                continue   # a dangling link
    return iter(sorted(out))


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a file"


def _refused(path: Path, why: str) -> InputResult:
    return InputResult(printable(str(path)), "", "?", "failed", error=f"{printable(str(path))}: {why}")


def portable_path(path: str | Path, roots: list[str]) -> str:
    """`path` as rows carry it: relative to the input root it was found under, that root's own
    name first (`mocap/walk/01.bvh` for /data/mocap/walk/01.bvh found in /data/mocap); a file named
    on its own is its name.  The build machine's absolute paths neither travel nor leak."""
    p = Path(path)
    for root in sorted(roots, key=len, reverse=True):
        r = Path(root)
        if p == r:
            return printable(p.name)
        if p.is_relative_to(r):
            return printable((Path(r.name or r.resolve().name) / p.relative_to(r)).as_posix())
    return printable(p.name)


def identify(path: Path, adapter: Adapter | None, portable: str = "") -> tuple[str, str]:
    """(content hash, identity) of an input.  The content hash (the adapter's fingerprint, else the
    file's SHA-256) names the take in its rows and finds byte-identical inputs; the identity adds
    what else decides its clips - the path as given (folders name data sets), the path rows carry
    (`portable`) and the companion files beside it, present or not - and names the cached part."""
    content = adapter.fingerprint(path) if adapter is not None and adapter.fingerprint else sha256_file(path)
    companions = [[c.name, sha256_file(c) if is_file(c) else None] for c in companions_of(adapter, path)]
    blob = json.dumps([printable(str(path)), portable, content, companions])
    return content, hashlib.sha256(blob.encode()).hexdigest()[:32]


def _cached(stem: str, parts_dir: Path, content: str, path: str) -> InputResult | None:
    """The recorded result of an earlier read of the same input, trusted only when its record is
    whole and its part's bytes hash to what the record says they were written as."""
    try:
        rec = json.loads((parts_dir / f"{stem}.json").read_text())
        res = InputResult(**{**{k: v for k, v in rec.items() if k != "part_sha256"}, "path": path})
    except (OSError, ValueError, TypeError):
        return None
    if res.sha256 != content or res.part != stem:
        return None
    if res.status == "ok" and res.clips:
        try:
            if mf.file_sha256(parts_dir / f"{stem}{PART_SUFFIX}") != rec.get("part_sha256"):
                return None
        except OSError:
            return None
    return res


@dataclass(frozen=True)
class Located:
    """Where an input's cached part is: its content hash, the path its rows carry, the part's stem."""
    content: str
    ident: str
    portable: str
    stem: str


def locate(path: Path, adapter: Adapter | None, settings: Settings) -> Located:
    """Hash the input (and its companions) and name its part; OSError when it cannot be read."""
    portable = portable_path(path, settings.roots)
    content, ident = identify(path, adapter, portable)
    return Located(content, ident, portable, f"{ident}-{settings.key_for(adapter)}")


def cached_result(path: Path, settings: Settings, parts_dir: Path) -> InputResult | None:
    """The intact cached result of `path` with these settings, or None (read it)."""
    try:
        at = locate(path, adapter_for(path), settings)
    except (OSError, ValueError):
        return None
    return _cached(at.stem, parts_dir, at.content, printable(str(path)))


def process_input(path: str, settings: Settings, parts_dir: str) -> InputResult:
    """Read one input into its part file (or an error record).  Runs in a worker process.

    The input and its companions are hashed before and after the read, and their inode, size and
    times are compared: a file rewritten while it was read is refused (and nothing is cached for
    it), so a part never holds another version's motion under this version's name - also when it
    was rewritten and set back during the read, which the hashes alone cannot see."""
    path_p = Path(path)
    shown = printable(path)
    adapter = adapter_for(path_p)
    name = adapter.name if adapter else "?"
    before = file_stamps(path_p, adapter)
    try:
        at = locate(path_p, adapter, settings)
    except OSError as e:
        return InputResult(shown, "", name, "failed", error=f"{shown}: cannot read: {e.strerror or e}")
    content, ident, portable, stem = at.content, at.ident, at.portable, at.stem
    parts = Path(parts_dir)
    cached = _cached(stem, parts, content, shown)
    if cached is not None:
        return cached
    result = InputResult(shown, content, name, "ok", part=stem)
    keep_record = True
    data = b""
    try:
        if adapter is None:
            raise AdapterError(shown, why_unread(path_p))
        clips: list[Clip] = []
        for take in adapter.read(path_p, **settings.options()):
            result.source_frames += len(take.times)
            result.warnings += take.warnings
            if take.provenance.source_sha256 != content:
                raise AdapterError(shown, "changed while it was being read (its content hash moved during the "
                                          "read); it is not used this time: rerun the build")
            take.provenance.source_path = portable
            try:
                clips += clipops.take_to_clips(take, max_frames=settings.max_frames, fps=settings.fps)
            except (clipops.ClipError, RetargetError) as e:
                raise AdapterError(shown, f"track {take.provenance.track}: {e}") from None
        if (identify(path_p, adapter, portable) != (content, ident) or file_stamps(path_p, adapter) != before
                or _deps_moved(settings, adapter)):
            raise AdapterError(shown, "changed while it was being read (it, a sidecar beside it or a model "
                                      "it uses was rewritten during the build); it is not used this time: "
                                      "rerun the build")
        table = clips_to_table(clips)
        problems = validate_table(table, settings.fps, settings.max_frames)
        if problems:
            raise AdapterError(shown, f"output fails validation: {problems[0]}")
        result.clips = table.num_rows
        result.frames = int(sum(c.n_frames for c in clips))
        buf = pa.BufferOutputStream()
        pq.write_table(table, buf, compression="zstd")
        data = buf.getvalue().to_pybytes()
        mf.atomic_write_bytes(parts / f"{stem}{PART_SUFFIX}", data)
    except AdapterError as e:
        result.status, result.error = "failed", printable(str(e))
        keep_record = "changed while it was being read" not in result.error
    except MemoryError:
        result.status, keep_record = "failed", False
        result.error = f"{shown}: out of memory reading this file" + (
            f" (over its bound of {_BOUND[0] / 2**20:.0f} MB; --max-memory sets it)" if _BOUND[0] else "")
    except FileNotFoundError as e:
        result.status, keep_record = "failed", False
        result.error = f"{shown}: disappeared while it was being read ({e.strerror}); rerun the build"
    except OSError as e:
        if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS):
            raise     # the output's trouble, not this file's: the build stops and says so
        result.status, keep_record = "failed", False
        result.error = f"{shown}: cannot read: {e.strerror or e}"
    except Exception as e:  # a bug must not stop the build: report it against the file
        result.status, keep_record = "failed", False
        result.error = printable(f"{shown}: internal error {type(e).__name__}: {e}")
        result.warnings.append(printable(traceback.format_exc(limit=3)))
    result.warnings = [printable(w) for w in result.warnings]
    if keep_record:
        rec = {k: v for k, v in asdict(result).items() if k != "path"}
        rec["part_sha256"] = hashlib.sha256(data).hexdigest() if data else None
        mf.atomic_write_json(parts / f"{stem}.json", rec)
    return result


def file_stamps(path: Path, adapter: Adapter | None) -> list[tuple[int, ...] | None]:
    """file_version of the input and of each companion (None: absent): whatever its bytes, a file
    replaced or written to since has another."""
    out: list[tuple[int, ...] | None] = []
    for f in [path, *companions_of(adapter, path)]:
        try:
            st = os.stat(f)
        except OSError:
            out.append(None)
            continue
        out.append(file_version(st))
    return out


def _deps_moved(settings: Settings, adapter: Adapter | None) -> bool:
    """Whether a file the adapter depends on changed since the build hashed it (by size/mtime)."""
    if adapter is None or not adapter.dependencies:
        return False
    before = settings.deps.get(adapter.name)
    if before is None:
        return False
    now = dependency_stamps(adapter, settings.options(), content=False)
    return [d[2:] for d in before] != [d[2:] for d in now]


# The memory bound of the input a worker is reading now (bytes; 0: none), for its error message.
_BOUND = [0]


def _worker_init(environ: dict[str, str]) -> None:
    """A pool worker: the build's environment (forkserver children inherit the fork server's,
    from whenever it started: a model found through $ANIMGAN_LIFTER must be the one the build
    hashed); leave Ctrl-C to the build, which stops the workers in order (see run_inputs); load
    what every read needs before any input's memory bound applies, so the bound measures the
    input, not the imports (the adapters, scipy's filters) or OpenBLAS's per-thread buffers
    (which abort the process when they cannot be allocated later)."""
    os.environ.clear()
    os.environ.update(environ)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import numpy as np
    import scipy.signal  # noqa: F401  (ops.clips imports it lazily)

    from animgan.adapters.base import adapters
    adapters()
    a = np.ones((256, 256))
    a @ a


def memory_limit(path: str, max_memory_mb: float | None) -> int:
    """The peak memory (bytes above the worker's own) one input may take: `max_memory_mb` if
    given (0: none), else its adapter's bound from the file size (adapters.base.memory_bound:
    512 MiB + 16 x the size)."""
    if max_memory_mb is not None:
        return int(max_memory_mb * 2**20)
    try:
        size = os.path.getsize(path)
    except OSError:
        size = 0
    adapter = adapter_for(Path(path))
    return (adapter.memory if adapter is not None and adapter.memory else memory_bound)(size)


def _vm_data() -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmData:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def bounded(work: Callable[[str, Settings, str], InputResult], limit: int, path: str, settings: Settings,
            parts_dir: str) -> InputResult:
    """`work` under a data-segment limit of `limit` bytes above what the worker holds now
    (RLIMIT_DATA: heap and private writable mappings, not code or shared libraries), so an
    allocation past it fails as MemoryError in this input alone.  Linux; elsewhere unbounded."""
    try:
        import resource
    except ImportError:
        return work(path, settings, parts_dir)
    now = _vm_data()
    if not limit or now is None:
        return work(path, settings, parts_dir)
    soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
    cap = now + limit
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_DATA, (cap, hard))
    _BOUND[0] = limit
    try:
        return work(path, settings, parts_dir)
    finally:
        _BOUND[0] = 0
        resource.setrlimit(resource.RLIMIT_DATA, (soft, hard))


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
    return InputResult(printable(path), "", adapter.name if adapter else "?", "failed",
                       error=f"{printable(path)}: {why}")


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


class BuildInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped the build; the parts of the inputs read so far are kept."""

    def __init__(self, done: int, total: int):
        super().__init__(f"{done} of {total} input(s) were read and are kept")
        self.done, self.total = done, total


INTERRUPT_GRACE_S = 3.0    # running inputs get this long to finish after Ctrl-C, then are killed


def run_inputs(files: list[Path], settings: Settings, parts_dir: Path, workers: int,
               progress: bool, timeout_s: float | None = None,
               work: Callable[[str, Settings, str], InputResult] = process_input,
               max_memory_mb: float | None = None) -> list[InputResult]:
    """Every input through `work` (process_input), in worker processes (`workers` = 0: in this
    process, for debugging: no time limit, memory bound or crash isolation).  Results in input
    order.  Ctrl-C cancels what has not started, gives running inputs INTERRUPT_GRACE_S to finish
    (a second Ctrl-C: none), then raises BuildInterrupted."""
    args = [str(f) for f in files]
    if not args:
        return []
    if workers <= 0:
        done: list[InputResult] = []
        try:
            for r in _progress((work(a, settings, str(parts_dir)) for a in args), len(args), "ingest", progress):
                done.append(r)
        except KeyboardInterrupt:
            raise BuildInterrupted(len(done), len(args)) from None
        return done
    # forkserver, not fork: forking a process that runs threads (Ray, onnxruntime, torch) can
    # leave a child holding a dead thread's lock; the workers then die (seen with Ray).
    ctx = multiprocessing.get_context("forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn")
    results: list[InputResult | None] = [None] * len(args)
    bar = _progress(None, len(args), "ingest", progress) if progress else None
    pool = ProcessPool(max_workers=min(workers, len(args)), context=ctx, initializer=_worker_init,
                       initargs=(dict(os.environ),))

    def submit(k: int, attempt: int) -> tuple[Future, tuple[int, int]]:
        limit = input_timeout(args[k], timeout_s)
        job = (work, memory_limit(args[k], max_memory_mb), args[k], settings, str(parts_dir))
        return pool.schedule(bounded, args=job, timeout=limit), (k, attempt)

    def settle(fut: Future, k: int, attempt: int) -> None:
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
                return
            results[k] = _lost(args[k], _death(e))
        if bar is not None:
            bar.update(1)

    pending: dict[Future, tuple[int, int]] = {}
    finished = False
    try:
        pending.update(submit(k, 0) for k in range(len(args)))
        while pending:
            done_now, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done_now:
                settle(fut, *pending.pop(fut))
        finished = True
    except KeyboardInterrupt:
        _wind_down(pool, pending, results)
        raise BuildInterrupted(sum(r is not None for r in results), len(args)) from None
    finally:
        if bar is not None:
            bar.close()
        if finished:
            pool.close()     # no work left: let every worker exit (stopping one still starting up
        else:                # makes it print a traceback: its semaphores are already gone)
            pool.stop()
        pool.join()
    return results  # type: ignore[return-value]


def _wind_down(pool: ProcessPool, pending: dict[Future, tuple[int, int]], results: list) -> None:
    """After Ctrl-C: cancel queued inputs, let running ones finish within the grace time."""
    for fut in pending:
        fut.cancel()              # a queued input never starts; a running one is not cancelled
    running = [f for f in pending if not f.cancelled()]
    try:
        finished, _ = wait(running, timeout=INTERRUPT_GRACE_S)
    except KeyboardInterrupt:     # a second Ctrl-C: no grace
        finished = set()
    for fut in finished:
        k, _ = pending[fut]
        try:
            results[k] = fut.result(timeout=0)
        except Exception:
            pass


def _split_companions(ignored: list[Path], results: list[InputResult]) -> tuple[list[Path], int]:
    """The ignored files less the inputs' declared companions (sidecars read with a take are not
    'left out'), and how many companions were found."""
    if not ignored:
        return ignored, 0
    known = adapters()
    comp = {os.path.realpath(c) for r in results if r.adapter in known
            for c in companions_of(known[r.adapter], Path(r.path))}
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
    linked: dict[int, str]               # kept near-duplicates (--keep-duplicates): row -> group_id
    summary: dict
    dropped_frames: int = 0


PLAN_COLUMNS = ["seq_id", "source", "dataset", "source_path", "source_sha256", "subject", "meta_json",
                "n_frames", "joint_positions", "root_position"]


def plan_rows(out: Path, results: list[InputResult], rule: str = splits.DEFAULT_RULE,
              keep_duplicates: bool = False) -> RowPlan:
    """Read the parts' grouping columns and fingerprints (in input order), find near-duplicates
    across inputs, and assign each group one split."""
    takes: list[splits.Take] = []
    prints: list[duplicates.Print] = []
    where: list[tuple[int, int]] = []             # global row -> (result index, row in its part)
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
            takes.append(splits.take_of(d["source"][i], d["dataset"][i], d["source_path"][i], d["subject"][i],
                                        meta, rule))
            prints.append(duplicates.Print(len(where), r.sha256, d["n_frames"][i],
                                           duplicates.fingerprint(jp[jps[i]:jps[i + 1]], root[rs[i]:rs[i + 1]]),
                                           f"{d['source'][i]}\0{d['dataset'][i]}"))
            where.append((k, i))
            ids.append(d["seq_id"][i])

    def load(row: int) -> tuple[np.ndarray, np.ndarray]:
        k, i = where[row]
        t = _plan_part(out, results[k].part, results[k].clips)
        jp, jps = frames_flat(t.column("joint_positions"), 63)
        root, rs = frames_flat(t.column("root_position"), 3)
        return jp[jps[i]:jps[i + 1]], root[rs[i]:rs[i + 1]]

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
        found.append({"seq_id": ids[row], "path": results[where[row][0]].path,
                      "same_as_seq_id": ids[rep], "same_as_path": results[where[rep][0]].path,
                      "pose_error_cm": round(100 * p["pose_m"], 2), "root_error_cm": round(100 * p["root_m"], 2),
                      "same_collection": same[row], "kept": row not in dropped, "split": split[row]})
    summary["clips"] = dict(Counter(s for i, s in enumerate(split) if i not in dropped))   # as written
    summary = {"rule": rule, **summary, "near_duplicate_clips": len(first), "near_duplicates_kept": keep_duplicates,
               "near_duplicates_within_a_collection": sum(same.values())}
    linked = {}
    if keep_duplicates:        # cross-collection copies kept: linked by group_id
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
    with pq.ParquetFile(out / PARTS / f"{r.part}{PART_SUFFIX}") as pf:     # no dataset layer (pandas)
        t = pf.read(columns=columns)
    if t.num_rows != r.clips or set(t.column("source_sha256").to_pylist()) - {r.sha256}:
        raise RuntimeError(f"{out / PARTS / r.part}{PART_SUFFIX}: does not hold the clips its record says "
                           f"({r.path}); remove {out / PARTS} and rebuild")
    return t


def assemble(out: Path, results: list[InputResult], settings: Settings, shard_rows: int,
             plan: RowPlan | None = None, stats: FeatureStats | None = None) -> list[dict]:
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
            if any(i in plan.linked for i in rows):     # kept near-duplicates: linked by group_id
                t = _link_duplicates(t, rows, plan)
            for s, w in writers.items():
                keep = [j for j, i in enumerate(rows) if i not in plan.dropped and plan.split[i] == s]
                if keep:
                    part = t if len(keep) == t.num_rows else t.take(pa.array(keep, pa.int64()))
                    w.add(part)
                    if stats is not None and s == "train":
                        stats.add(part)
    return [entry for w in writers.values() for entry in w.close()]


def build(paths: list[str | Path], out: str | Path, settings: Settings | None = None,
          workers: int | None = None, shard_rows: int = DEFAULT_SHARD_ROWS,
          progress: bool = True, executor: str = "local", address: str | None = None,
          timeout_s: float | None = None, max_memory_mb: float | None = None, wait_lock: bool = False,
          lock: bool = True, split_by: str = splits.DEFAULT_RULE, keep_duplicates: bool = False) -> dict:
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
    args = (paths, out, settings or Settings(), workers, shard_rows, progress, executor, address, timeout_s,
            max_memory_mb, split_by, keep_duplicates)
    if not lock:     # the caller holds OUT's lock (the CLI, across ingest and stages)
        return _build_locked(*args)
    with outlock.hold(out, wait=wait_lock):
        return _build_locked(*args)


def _build_locked(paths, out: Path, settings: Settings, workers, shard_rows, progress, executor, address,
                  timeout_s, max_memory_mb, split_by, keep_duplicates) -> dict:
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
            read = run_inputs(todo, settings, out / PARTS, workers, progress, timeout_s,
                              max_memory_mb=max_memory_mb)
        else:
            raise ValueError(f"unknown executor {executor!r} (local or ray)")
    except BuildInterrupted as e:
        raise BuildInterrupted(e.done + len(files) - len(todo), len(files)) from None
    except KeyboardInterrupt:       # Ray's: its tasks are gone with it; finished parts are kept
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
        "totals": {"inputs": len(results), "ok": sum(r.status == "ok" for r in results),
                   "failed": len(failures), "duplicates": len(byte_duplicates),
                   "clips": sum(s["rows"] for s in shards),
                   "frames": sum(r.frames for r in results if r.status == "ok") - plan.dropped_frames,
                   "ignored_files": len(ignored), "companion_files": companions,
                   "near_duplicates": len(plan.near_duplicates),
                   "near_duplicates_dropped": len(plan.dropped)},
        "split": plan.summary,
        "statistics": stats.result(),
        "inputs": [{"path": r.path, "sha256": r.sha256, "adapter": r.adapter, "status": r.status,
                    "clips": r.clips, "source_frames": r.source_frames, "error": r.error}
                   for r in results],
    }
    report = {"failures": failures, "duplicates": byte_duplicates, "near_duplicates": plan.near_duplicates,
              "options_not_used": options_not_used(settings, results),
              "ignored": [printable(str(p)) for p in ignored],
              "warnings": {r.path: r.warnings for r in results if r.warnings},
              "seconds": round(time.time() - t0, 3)}
    mf.atomic_write_json(out / mf.REPORT, report)
    mf.atomic_write_json(out / mf.MANIFEST, manifest)
    drop_stale_stages(out, mf.ingest_id(manifest))
    hub.write_readme(out)
    _remove_unlisted(out, shards, results)
    return manifest


def options_not_used(settings: Settings, results: list[InputResult]) -> dict[str, list[str]]:
    """Each read option this build set -> the adapters of its inputs that do not take it (the
    option had no effect on their files)."""
    known = adapters()
    used = sorted({r.adapter for r in results if r.adapter in known})
    return {k: names for k, v in settings.options().items()
            if v and (names := [a for a in used if k not in honoured_options(known[a])])}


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
        if f.name not in keep:      # other inputs', temporaries, and parts of older layouts
            f.unlink(missing_ok=True)
    for f in out.glob(".*.tmp"):   # a manifest or report write cut short by a kill
        f.unlink(missing_ok=True)
