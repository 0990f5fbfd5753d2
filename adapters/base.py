"""What every adapter shares: the error type, the registry and small file helpers."""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from tokenize import TokenError
from typing import IO, Any, Callable, Iterator

from animgan.core import jsonsafe
from animgan.core.files import sha256_file
from animgan.core.motion import Take
from animgan.core.text import printable  # noqa: F401  (where the adapters and the pipeline take it from)

MAX_FILE_BYTES = 2 * 1024**3  # refuse anything larger before reading it


class AdapterError(Exception):
    """A source file that cannot be used; the message names the file and the reason."""

    def __init__(self, path: str | os.PathLike, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


# The read options the build passes to every adapter (`animgan build --unit/--up/--joint-map/
# --lifter/--body-model`): unit ("m", "cm", ...: the source's length unit, else detected), up ("y"
# or "z": the source's up axis, else detected), joint_map (a JSON file: canonical body point ->
# the rig's joint name), lifter (the 2D -> 3D model for 2D keypoints), body_model (a SMPL-family
# model for SMPL parameters).  Only those set are passed.  An adapter honours the ones its read()
# names as parameters (`honoured_options`); the build reports a set option that a used adapter
# does not take, instead of letting it pass silently.
BUILD_OPTIONS = ("unit", "up", "joint_map", "lifter", "body_model")


@dataclass(frozen=True)
class Adapter:
    name: str
    extensions: tuple[str, ...]
    read: Callable[..., Iterator[Take]]  # read(path, **options) -> takes (options: BUILD_OPTIONS)
    sniff: Callable[[Path], bool] | None = None  # content check when the extension is shared
    # The identity of the take a file stands for, when that is more than the file itself (a
    # folder of per-frame files): the build caches and de-duplicates by it.  Default: sha256_file.
    fingerprint: Callable[[Path], str] | None = None
    # Files beside an input that decide its clips (label sidecars, description tables), whether
    # they exist or not: the build hashes them with the input, so an edited, added or removed
    # sidecar rebuilds the take instead of serving stale labels.  Default: `<stem>.labels.json`.
    companions: Callable[[Path], list[Path]] | None = None
    # Files the output depends on through the options or the environment (models found by
    # path or $VARIABLE), given the read options: hashed once per build into the cache key.
    dependencies: Callable[[dict], list[Path]] | None = None
    # Peak memory one input may take above the worker's own (bytes, from the file size); the
    # local build enforces it, so a hostile file fails by itself.  Default: memory_bound.
    memory: Callable[[int], int] | None = None
    # The bytes of data one input stands for, when that is more than the file (a folder of
    # per-frame files: all of them): its memory and time bounds are figured from it.  Default:
    # the file's size.
    size: Callable[[Path], int] | None = None


def content_hash(adapter: Adapter | None, path: Path) -> str:
    """The content hash that names an input's take: the adapter's fingerprint, else the file's
    SHA-256 (the build keys its rows by it; the viewer checks a source against it)."""
    return adapter.fingerprint(path) if adapter is not None and adapter.fingerprint else sha256_file(path)


def honoured_options(adapter: Adapter) -> set[str]:
    """The BUILD_OPTIONS the adapter's read() takes by name (the rest it ignores)."""
    import inspect

    return set(inspect.signature(adapter.read).parameters) & set(BUILD_OPTIONS)


_REGISTRY: dict[str, Adapter] = {}


def register(adapter: Adapter) -> Adapter:
    _REGISTRY[adapter.name] = adapter
    return adapter


def adapters() -> dict[str, Adapter]:
    from animgan import adapters as _pkg  # noqa: F401  (imports every adapter module)

    return dict(_REGISTRY)


def adapter_for(path: Path) -> Adapter | None:
    """The adapter that reads `path`, by extension then content; None if no adapter does."""
    name = path.name.lower()
    for a in adapters().values():
        if any(name.endswith(ext) for ext in a.extensions):
            if a.sniff is None or a.sniff(path):
                return a
    return None


def claimants(path: Path) -> list[str]:
    """Adapters whose extensions match `path`, whatever its content."""
    name = path.name.lower()
    return [a.name for a in adapters().values() if any(name.endswith(ext) for ext in a.extensions)]


def why_unread(path: Path) -> str:
    """Why adapter_for(path) is None, in words for the report."""
    by_ext = claimants(path)
    if by_ext:
        return (
            f"no adapter reads this file: its extension is read by {', '.join(by_ext)}, but its "
            f"content is none of theirs (damaged, or another program's {path.suffix or 'file'})"
        )
    return f"no adapter reads this file (no adapter takes the extension {path.suffix or '(none)'!r})"


def input_size(adapter: Adapter | None, path: Path) -> int:
    """The bytes `path` stands for as an input (Adapter.size); 0 when it cannot be looked at."""
    try:
        return adapter.size(path) if adapter is not None and adapter.size else os.path.getsize(path)
    except OSError:
        return 0


def memory_bound(size: int) -> int:
    """The default per-input memory bound: 512 MiB plus 16 times the file's size (a valid BVH
    peaks near 13x its size: text, float parse, FK at the source rate)."""
    return 512 * 2**20 + 16 * int(size)


def default_companions(path: Path) -> list[Path]:
    return [path.with_suffix(".labels.json")]


def companions_of(adapter: Adapter | None, path: Path) -> list[Path]:
    if adapter is None:
        return []
    return list(adapter.companions(path) if adapter.companions else default_companions(path))


def is_file(path: str | os.PathLike) -> bool:
    """Path.is_file that answers False, instead of raising, for a name the OS cannot hold (a
    sidecar name past NAME_MAX beside a long input name) or a path it cannot look at."""
    try:
        return Path(path).is_file()
    except (OSError, ValueError):
        return False


MAX_SIDECAR_BYTES = 65536


def labels_sidecar(path: str | os.PathLike) -> dict:
    """animgan's own `<stem>.labels.json` beside an input ({"dataset", "label", "style",
    "subject", "take", ...}); {} when absent or unusable (read_labels_sidecar says why)."""
    return read_labels_sidecar(path)[0]


def read_labels_sidecar(path: str | os.PathLike) -> tuple[dict, list[str]]:
    """labels_sidecar, and the warnings of a sidecar that is there but cannot be used (too
    large, not text, not JSON within core.jsonsafe's bounds, not an object)."""
    side = Path(path).with_suffix(".labels.json")
    meta, problem = read_sidecar_json(side)
    if problem is None and meta is not None and not isinstance(meta, dict):
        problem = sidecar_warning(side, "not a JSON object")
    return (meta if isinstance(meta, dict) else {}), ([problem] if problem else [])


def read_sidecar_json(side: Path, limit: int = MAX_SIDECAR_BYTES) -> tuple[Any, str | None]:
    """The JSON of a sidecar beside an input: (document, None); (None, None) when there is none;
    (None, warning) when it cannot be read.  A damaged sidecar costs what it says (labels), never
    the take, and the warning (report.json: warnings) names the file and the problem."""
    if not is_file(side):
        return None, None
    try:
        if side.stat().st_size > limit:
            return None, sidecar_warning(side, f"over {limit} bytes")
        return jsonsafe.loads(side.read_text(encoding="utf-8")), None
    except UnicodeDecodeError:
        return None, sidecar_warning(side, "not UTF-8 text")
    except OSError as e:
        return None, sidecar_warning(side, f"cannot be read ({e.strerror or e})")
    except jsonsafe.BadJSON as e:
        return None, sidecar_warning(side, str(e))


def sidecar_warning(side: Path, problem: str) -> str:
    return f"{printable(str(side))}: sidecar not used ({problem}): the take is built without what it says"


MAX_JOINT_MAP_BYTES = 1024**2


def load_joint_map(path: str | os.PathLike) -> dict[str, str]:
    """A `--joint-map` file: a JSON object of canonical body point -> the rig's joint name.
    ValueError with one line (naming neither the option nor the file: the caller does) when it
    is not one, read within core.jsonsafe's bounds."""
    size = os.path.getsize(path)
    if size > MAX_JOINT_MAP_BYTES:
        raise ValueError(f"{size} bytes, over the {MAX_JOINT_MAP_BYTES}-byte limit of a joint mapping")
    try:
        data = jsonsafe.loads(Path(path).read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ValueError("not UTF-8 text") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise ValueError("a joint mapping is a JSON object of canonical point -> joint name")
    return data


def npy_header(f: IO[bytes]) -> tuple[Any, tuple[int, ...]] | None:
    """(dtype, shape) an .npy stream's header declares, read without loading or unpickling its
    data; None when it is not a readable .npy header (numpy parses the header as a Python
    literal, so a damaged one raises any of these)."""
    import numpy as np

    try:
        version = np.lib.format.read_magic(f)
        read = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
        if version not in read:
            return None
        shape, _, dtype = read[version](f)
    except (OSError, ValueError, SyntaxError, TypeError, TokenError):
        return None
    return dtype, tuple(shape)


def read_head(path: str | os.PathLike, n: int) -> bytes:
    """The first `n` bytes of a file, for a cheap content check (b"" when it cannot be read)."""
    try:
        with open(path, "rb") as f:
            return f.read(n)
    except OSError:
        return b""


def read_bytes_checked(path: str | os.PathLike, limit: int = MAX_FILE_BYTES, kind: str = "") -> bytes:
    """A whole file, refused when empty or over `limit` bytes (checked before reading)."""
    size = os.path.getsize(path)
    if size == 0:
        raise AdapterError(path, "empty file")
    if size > limit:
        raise AdapterError(path, f"file is {size} bytes, over the {limit}-byte limit{kind}")
    return Path(path).read_bytes()


@dataclass(frozen=True)
class Source:
    """The bytes of a source file as read once, and their SHA-256.  An adapter that parses these
    bytes names its take by this hash, not by hashing the file again: a file rewritten between the
    two reads (and back) would otherwise give one version's motion under another's name."""

    path: str
    data: bytes
    sha256: str

    def text(self) -> str:
        return decode_text(self.data, self.path)


def read_source(path: str | os.PathLike, limit: int = MAX_FILE_BYTES, kind: str = "") -> Source:
    data = read_bytes_checked(path, limit, kind)
    return Source(str(path), data, hashlib.sha256(data).hexdigest())


def decode_text(data: bytes, path: str | os.PathLike) -> str:
    """Text of a file's bytes (UTF-8, else Latin-1); binary data is an AdapterError."""
    if b"\x00" in data[:65536]:
        raise AdapterError(path, "binary data where text was expected")
    for enc in ("utf-8-sig", "latin-1"):
        try:
            return data.decode(enc)
        except UnicodeDecodeError:
            continue
    raise AdapterError(path, "not decodable as text")  # pragma: no cover (latin-1 decodes all)


def read_text(path: str | os.PathLike, limit: int = MAX_FILE_BYTES) -> str:
    """Read a text file with a size check first; undecodable bytes are an AdapterError."""
    return decode_text(read_bytes_checked(path, limit), path)


def read_label_sidecar(*candidates: Path) -> dict:
    """The first `*.labels.json` sidecar that exists: {"label", "style", "subject", "text"} (strings
    only; anything else is ignored).  A damaged sidecar costs only the labels (tag
    `bad-sidecar-json`, and its problem in "warnings")."""
    for side in candidates:
        meta, problem = read_sidecar_json(side, limit=65535)
        if problem is not None:
            return {"tags": ["bad-sidecar-json"], "warnings": [problem]}
        if isinstance(meta, dict):
            out = {k: meta[k] for k in ("label", "style", "subject") if isinstance(meta.get(k), str)}
            if isinstance(meta.get("text"), list):
                out["text"] = [t for t in meta["text"] if isinstance(t, str)]
            return out
    return {}


def label_provenance(labels: dict) -> dict:
    """The `Provenance` fields a label sidecar's dict (`read_label_sidecar`) gives: label, style,
    subject, text and tags (missing ones None, or empty)."""
    return dict(
        label=labels.get("label"),
        style=labels.get("style"),
        subject=labels.get("subject"),
        text=labels.get("text", []),
        tags=list(labels.get("tags", [])),
    )
