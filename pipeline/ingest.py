"""One input of a build, read into its part (which files a build reads is `pipeline.inputs`): how an
input is named (`identify`: its content, its path and the companion files beside it, with the
build settings and the content of any model its adapter uses) and read (`process_input`, run in
a worker) into a per-input part in OUT/.parts/ (`pipeline.parts`: clips and record in one file).

An unchanged input is never read twice: its part is reused when it is intact (its seal checks)
and its record names the input's content and identity.  A part's file name is its slot, from the
input's path and the settings (`part_stem`), so the build finds the inputs that have no part
without hashing them.  An input is hashed before it is read and the read's own hash compared with
it, and its inode, size and times are compared before and after: a file rewritten during a build
is refused, never cached.  One whose times are too recent to tell a rewrite in the same clock
tick (RACY_S) is hashed again after the read too.
"""

from __future__ import annotations

import dataclasses
import errno
import functools
import hashlib
import json
import os
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from animgan.adapters import base as adapter_base
from animgan.adapters.base import Adapter, AdapterError, adapter_for, companions_of, is_file, printable, why_unread
from animgan.core.files import file_version, sha256_file
from animgan.core.motion import Clip
from animgan.ops import clips as clipops
from animgan.ops import resample
from animgan.ops.retarget import RetargetError
from animgan.pipeline.parts import PART_SUFFIX, PartError, plan_info, read_part, write_part
from animgan.pipeline.rows import clips_to_table
from animgan.schemas.shards import validate_table

# A file whose mtime or ctime is this close to the time it was stamped may be rewritten within
# the same timestamp tick (coarse on many file systems, 2 s on FAT) without its stamps moving: it
# is hashed again after its read.
RACY_S = 3.0

# bump when the output of the same input changes (3: foot pitch; 4: schema 2, `derived_from`;
# 5: absurd rates and values refused, core.limits)
PIPELINE_VERSION = "5"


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
        # the fields other than those two are scalars: no deep copy (asdict) needed
        shared = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("deps", "roots")}
        blob = json.dumps({**shared, "v": PIPELINE_VERSION}, sort_keys=True)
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
    plan: dict | None = None  # what row planning needs of its clips (parts.plan_info)
    # CPU seconds of this read by step (INNER_STEPS, then "total"); empty when it came from a part
    seconds: dict[str, float] = field(default_factory=dict)


# The steps of the inner path (adapter read -> retargeting -> rows -> validation); the rest of a
# read's CPU time (hashing, stamps, the cache lookup, the part write) is its overhead.
INNER_STEPS = ("read", "retarget", "rows", "validate")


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
    content = adapter_base.content_hash(adapter, path)
    companions = [[c.name, sha256_file(c) if is_file(c) else None] for c in companions_of(adapter, path)]
    blob = json.dumps([printable(str(path)), portable, content, companions])
    return content, hashlib.sha256(blob.encode()).hexdigest()[:32]


def part_stem(path: Path, portable: str, key: str) -> str:
    """The file stem of an input's part: its slot, from the path as given and the path rows
    carry (exactly, not their printable forms), and the part key (Settings.key_for).  The content
    is not in the name but in the record, so whether an input has a part at all is one name
    looked up, with nothing hashed."""
    blob = os.fsencode(str(path)) + b"\0" + portable.encode("utf-8", "surrogateescape")
    return f"{hashlib.sha256(blob).hexdigest()[:32]}-{key}"


@dataclass(frozen=True)
class Located:
    """An input, hashed: its content hash, its identity, the path its rows carry, its part's stem."""

    content: str
    ident: str
    portable: str
    stem: str


def locate(path: Path, adapter: Adapter | None, settings: Settings) -> Located:
    """Hash the input (and its companions) and name its part; OSError when it cannot be read."""
    portable = portable_path(path, settings.roots)
    content, ident = identify(path, adapter, portable)
    return Located(content, ident, portable, part_stem(path, portable, settings.key_for(adapter)))


_FIELDS = {f.name for f in dataclasses.fields(InputResult)} - {"path"}


def _cached(at: Located, parts_dir: Path, path: str) -> InputResult | None:
    """The recorded result of an earlier read of the same input: only from an intact part (its
    seal checks) whose record names this input's content and identity and this part."""
    try:
        rec, _ = read_part(parts_dir / f"{at.stem}{PART_SUFFIX}", table=False)
        res = InputResult(**{k: v for k, v in rec.items() if k in _FIELDS}, path=path)
    except (OSError, PartError, TypeError):
        return None
    if res.sha256 != at.content or rec.get("ident") != at.ident or res.part != at.stem:
        return None
    if rec.get("clips_in_part") != (res.clips if res.status == "ok" else 0):
        return None
    return res


def cached_results(files: list[Path], settings: Settings, parts_dir: Path) -> list[InputResult | None]:
    """The intact cached result of each input with these settings, or None (read it).  An input
    whose slot has no part is not hashed: a first build hashes nothing here."""
    try:
        present = set(os.listdir(parts_dir))
    except OSError:
        present = set()
    keys: dict[str, str] = {}
    out: list[InputResult | None] = []
    for f in files:
        adapter = adapter_for(f)
        name = adapter.name if adapter is not None else ""
        if name not in keys:
            keys[name] = settings.key_for(adapter)
        portable = portable_path(f, settings.roots)
        if f"{part_stem(f, portable, keys[name])}{PART_SUFFIX}" not in present:
            out.append(None)
            continue
        try:
            at = locate(f, adapter, settings)
        except (OSError, ValueError):
            out.append(None)
            continue
        out.append(_cached(at, parts_dir, printable(str(f))))
    return out


def _write_part(parts: Path, at: Located, result: InputResult, table: pa.Table | None = None) -> None:
    """The part of `result`: its clips and its record (no asdict: it deep-copies the plan)."""
    rec = {f.name: getattr(result, f.name) for f in dataclasses.fields(result) if f.name not in ("path", "seconds")}
    rec["ident"] = at.ident
    rec["clips_in_part"] = table.num_rows if table is not None else 0
    write_part(parts / f"{at.stem}{PART_SUFFIX}", table, rec)


def _racy(stamps: list[tuple[int, ...] | None], stamped_ns: int) -> bool:
    """Whether a stamp is too recent to show a rewrite within its file system's timestamp tick."""
    since = stamped_ns - int(RACY_S * 1e9)
    return any(s is not None and max(s[3], s[4]) >= since for s in stamps)


def process_input(path: str, settings: Settings, parts_dir: str) -> InputResult:
    """Read one input into its part file (or an error record).  Runs in a worker process.

    The input and its companions are hashed before the read, and the read's own hash of the
    bytes it parsed must be that one; their inode, size and times are compared before and after
    (and, when those are too recent to tell, the hashes too): a file rewritten while it was read
    is refused (and nothing is cached for it), so a part never holds another version's motion
    under this version's name - also when it was rewritten and set back during the read, which
    the hashes alone cannot see."""
    cpu0 = time.process_time()
    path_p = Path(path)
    shown = printable(path)
    adapter = adapter_for(path_p)
    name = adapter.name if adapter else "?"
    stamped_ns = time.time_ns()
    before = file_stamps(path_p, adapter)
    try:
        at = locate(path_p, adapter, settings)
    except OSError as e:
        return InputResult(shown, "", name, "failed", error=f"{shown}: cannot read: {e.strerror or e}")
    content, ident, portable, stem = at.content, at.ident, at.portable, at.stem
    parts = Path(parts_dir)
    cached = _cached(at, parts, shown)
    if cached is not None:
        return cached
    result = InputResult(shown, content, name, "ok", part=stem)
    keep_record = True
    written = False
    try:
        if adapter is None:
            raise AdapterError(shown, why_unread(path_p))
        clips: list[Clip] = []
        spent = dict.fromkeys(INNER_STEPS, 0.0)
        takes = iter(adapter.read(path_p, **settings.options()))
        while True:
            t = time.process_time()
            take = next(takes, None)
            spent["read"] += time.process_time() - t
            if take is None:
                break
            result.source_frames += len(take.times)
            result.warnings += take.warnings
            if take.provenance.source_sha256 != content:
                raise AdapterError(
                    shown,
                    "changed while it was being read (its content hash moved during the "
                    "read); it is not used this time: rerun the build",
                )
            take.provenance.source_path = portable
            t = time.process_time()
            try:
                clips += clipops.take_to_clips(take, max_frames=settings.max_frames, fps=settings.fps)
            except (clipops.ClipError, RetargetError) as e:
                raise AdapterError(shown, f"track {take.provenance.track}: {e}") from None
            spent["retarget"] += time.process_time() - t
        # the stamps (device, inode, size, mtime, ctime) move with any rewrite, also one set back;
        # the hashes again only where the times are too recent for that
        if (
            file_stamps(path_p, adapter) != before
            or _deps_moved(settings, adapter)
            or (_racy(before, stamped_ns) and identify(path_p, adapter, portable) != (content, ident))
        ):
            raise AdapterError(
                shown,
                "changed while it was being read (it, a sidecar beside it or a model "
                "it uses was rewritten during the build); it is not used this time: "
                "rerun the build",
            )
        t = time.process_time()
        table = clips_to_table(clips)
        spent["rows"] = time.process_time() - t
        problems = validate_table(table, settings.fps, settings.max_frames)
        spent["validate"] = time.process_time() - t - spent["rows"]
        if problems:
            raise AdapterError(shown, f"output fails validation: {problems[0]}")
        result.clips = table.num_rows
        result.frames = int(sum(c.n_frames for c in clips))
        result.plan = plan_info(table) if table.num_rows else None
        result.warnings = [printable(w) for w in result.warnings]
        _write_part(parts, at, result, table)
        written = True
        result.seconds = {**spent, "total": time.process_time() - cpu0}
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
        result.error = printable(f"{shown}: internal error {type(e).__name__}: {e} (a bug: rerun with --debug)")
        if os.environ.get("ANIMGAN_DEBUG"):  # `animgan --debug`: the traceback, for a bug report
            result.warnings.append(printable(traceback.format_exc(limit=3)))
    result.warnings = [printable(w) for w in result.warnings]
    if result.status != "ok":
        result.clips = result.frames = 0
        result.plan = None
    if keep_record and not written:
        _write_part(parts, at, result)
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
