"""One input of a build, read into its part: which files a build reads (`list_inputs`), how an
input is named (`identify`: its content, its path and the companion files beside it, with the
build settings and the content of any model its adapter uses) and read (`process_input`, run in
a worker) into a per-input part in OUT/.parts/, written atomically.

An unchanged input is never read twice: its part is reused when its record is whole and the
part's bytes hash to what the record says.  An input is hashed before and after it is read, and
its inode, size and times are compared: a file rewritten during a build is refused, never cached.
"""

from __future__ import annotations

import dataclasses
import errno
import functools
import hashlib
import json
import os
import stat
import traceback
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from animgan.adapters.base import Adapter, AdapterError, adapter_for, companions_of, is_file, printable, why_unread
from animgan.core.files import atomic_write_bytes, atomic_write_json, file_version, sha256_file
from animgan.core.motion import Clip
from animgan.ops import clips as clipops
from animgan.ops import resample
from animgan.ops.retarget import RetargetError
from animgan.pipeline.rows import clips_to_table
from animgan.schemas.shards import validate_table

PARTS = ".parts"
# A part is Parquet, but not named *.parquet: a recursive glob over OUT finds every clip once
# (in the shards), never again in the build's private cache.
PART_SUFFIX = ".part"

# bump when the output of the same input changes (3: foot pitch; 4: schema 2, `derived_from`)
PIPELINE_VERSION = "4"


@dataclass
class Settings:
    unit: str | None = None
    up: str | None = None
    joint_map: str | None = None
    max_frames: int = clipops.MAX_FRAMES
    fps: float = resample.TARGET_FPS  # the data set's rate (the method's 5 fps)
    lifter: str | None = None  # 2D -> 3D lifting model for 2D keypoint files
    body_model: str | None = None  # a user's SMPL-family model (.npz) for SMPL parameters
    # adapter -> [[path, sha256 or None, size, mtime_ns], ...] of the files it depends on beyond
    # its input (models found through options or the environment): see resolve_dependencies
    deps: dict[str, list] = field(default_factory=dict)
    # the input roots named on the command line: rows carry source_path relative to them
    roots: list[str] = field(default_factory=list)

    def key(self) -> str:
        """The settings every input shares (not the per-adapter dependencies, nor the roots: an
        input's own path is in its identity)."""
        blob = json.dumps(
            {**{k: v for k, v in asdict(self).items() if k not in ("deps", "roots")}, "v": PIPELINE_VERSION},
            sort_keys=True,
        )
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
    status: str  # "ok", "failed", "duplicate"
    clips: int = 0
    frames: int = 0
    source_frames: int = 0
    error: str | None = None
    warnings: list[str] = field(default_factory=list)
    part: str | None = None  # the cached part's file stem under OUT/.parts/


def list_inputs(paths: Iterable[str | Path]) -> tuple[list[Path], list[Path], list[InputResult]]:
    """The inputs (unique, in order), the files found in folders that no adapter reads, and the
    paths named on the command line that cannot be inputs (missing, a FIFO...), as failures.

    A file named on its own is always an input, so one no adapter reads is a failure with its
    reason; a folder's other files (READMEs, description tables beside the takes) are only
    listed as ignored.  Symlinked subfolders are followed (each real folder once).  Nothing that
    is not a regular file is ever opened: opening a FIFO would block the build."""
    found: list[Path] = []
    ignored: list[Path] = []
    bad: list[InputResult] = []
    for p in paths:
        p = Path(p)
        try:
            st = os.stat(p)
        except OSError as e:
            bad.append(
                _refused(p, "no such file or folder" if e.errno == errno.ENOENT else f"cannot open: {e.strerror}")
            )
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
                continue  # a dangling link
    return iter(sorted(out))


def _file_kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
    ):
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
            if sha256_file(parts_dir / f"{stem}{PART_SUFFIX}") != rec.get("part_sha256"):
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
                raise AdapterError(
                    shown,
                    "changed while it was being read (its content hash moved during the "
                    "read); it is not used this time: rerun the build",
                )
            take.provenance.source_path = portable
            try:
                clips += clipops.take_to_clips(take, max_frames=settings.max_frames, fps=settings.fps)
            except (clipops.ClipError, RetargetError) as e:
                raise AdapterError(shown, f"track {take.provenance.track}: {e}") from None
        if (
            identify(path_p, adapter, portable) != (content, ident)
            or file_stamps(path_p, adapter) != before
            or _deps_moved(settings, adapter)
        ):
            raise AdapterError(
                shown,
                "changed while it was being read (it, a sidecar beside it or a model "
                "it uses was rewritten during the build); it is not used this time: "
                "rerun the build",
            )
        table = clips_to_table(clips)
        problems = validate_table(table, settings.fps, settings.max_frames)
        if problems:
            raise AdapterError(shown, f"output fails validation: {problems[0]}")
        result.clips = table.num_rows
        result.frames = int(sum(c.n_frames for c in clips))
        buf = pa.BufferOutputStream()
        pq.write_table(table, buf, compression="zstd")
        data = buf.getvalue().to_pybytes()
        atomic_write_bytes(parts / f"{stem}{PART_SUFFIX}", data)
    except AdapterError as e:
        result.status, result.error = "failed", printable(str(e))
        keep_record = "changed while it was being read" not in result.error
    except MemoryError:
        result.status, keep_record = "failed", False
        result.error = f"{shown}: out of memory reading this file" + (
            f" (over its bound of {MEMORY_BOUND[0] / 2**20:.0f} MB; --max-memory sets it)" if MEMORY_BOUND[0] else ""
        )
    except FileNotFoundError as e:
        result.status, keep_record = "failed", False
        result.error = f"{shown}: disappeared while it was being read ({e.strerror}); rerun the build"
    except OSError as e:
        if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS):
            raise  # the output's trouble, not this file's: the build stops and says so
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
        atomic_write_json(parts / f"{stem}.json", rec)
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


# The memory bound of the input this worker is reading now (bytes; 0: none), for its error
# message; set by the local pool around each read.
MEMORY_BOUND = [0]
