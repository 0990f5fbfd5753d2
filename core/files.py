"""Writing and hashing whole files, the one way every part of animgan does it.

An atomic write goes to a temporary beside the target (`tmp_name`), is flushed and fsynced, and
is renamed over the target with os.replace; the folder is then fsynced too (where the OS lets a
folder be opened), so the rename itself survives a power cut.  A reader therefore sees the old
file or the new one, never part of one, and whatever stops a write (a full disk, an exception in
the writer, Ctrl-C) removes the temporary and leaves the old file as it was.  An OSError that
names no file is raised again naming the target, so "No space left on device" says where.

- `atomic_write_bytes`, `atomic_write_text`, `atomic_write_json`: the data in hand;
- `atomic_open`: a file object for writers that stream (np.savez, torch.save, a parquet writer);
- `atomic_path`: a temporary *path* for writers that only take a file name (ezc3d, ONNX export,
  a matplotlib animation), which the caller writes and this then fsyncs and renames.

`sync=False` (atomic_open, atomic_write_bytes) renames without either fsync: still all or nothing
for every reader while the system runs, but after a power cut the file may be empty or short.
Only for a cache whose every read checks the content (a build's parts, pipeline.parts).

`fsync_dir` makes a rename in a folder durable (for a writer that renames a whole folder);
`sha256_file` hashes a file in 1 MB blocks; `file_version` names one version of a file for a
cache key.  Standard library only."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

_BLOCK = 1 << 20


def tmp_name(path: str | os.PathLike) -> Path:
    """The temporary beside `path` (hidden, with the writer's pid); a long name is shortened so
    the temporary fits NAME_MAX when `path` itself does."""
    path = Path(path)
    name = (
        path.name
        if len(path.name.encode(errors="surrogateescape")) <= 200
        else hashlib.sha256(path.name.encode(errors="surrogateescape")).hexdigest()[:16]
    )
    return path.with_name(f".{name}.{os.getpid()}.tmp")


def fsync_dir(folder: Path) -> None:
    """Make a rename in `folder` durable; a platform or file system that cannot open or fsync a
    folder (Windows, some network mounts) is left to its own guarantees."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fail(tmp: Path, path: Path, e: BaseException) -> None:
    """Remove the temporary; name the target in an OSError that names no file (else return, and
    the caller re-raises `e` as it was)."""
    tmp.unlink(missing_ok=True)
    if isinstance(e, OSError) and not e.filename and e.errno is not None:  # name the file a full disk stopped
        raise OSError(e.errno, e.strerror, str(path)) from None


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """A temporary path beside `path` (ending in `suffix`, for writers that go by the file
    name's ending) for the caller to write; on leaving the block it is fsynced and renamed over
    `path`.  Whatever stops the block or the rename removes the temporary."""
    path = Path(path)
    tmp = tmp_name(path)
    if suffix:
        tmp = tmp.with_name(tmp.name + suffix)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY if os.name == "posix" else os.O_RDWR)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException as e:
        _fail(tmp, path, e)
        raise
    fsync_dir(path.parent)


@contextlib.contextmanager
def atomic_open(
    path: str | os.PathLike, mode: str = "wb", encoding: str | None = None, sync: bool = True
) -> Iterator[IO[Any]]:
    """A file object on a temporary beside `path` ("wb", or "w" for text with `encoding`,
    default UTF-8); on leaving the block it is flushed, fsynced (unless `sync` is False, see the
    module docstring) and renamed over `path`.  Whatever stops the block or the rename removes
    the temporary and leaves `path` as it was."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_open: mode {mode!r} (only 'wb' or 'w')")
    path = Path(path)
    tmp = tmp_name(path)
    try:
        with open(tmp, mode, encoding=None if "b" in mode else (encoding or "utf-8")) as f:
            yield f
            if sync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        _fail(tmp, path, e)
        raise
    if sync:
        fsync_dir(path.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, sync: bool = True) -> None:
    """Write to a temporary, fsync (unless `sync` is False), rename: a reader sees the old file
    or the new one, never part of one; whatever stops the write (a full disk, Ctrl-C) removes the
    temporary."""
    with atomic_open(path, "wb", sync=sync) as f:
        f.write(data)


def write_sealed(path: str | os.PathLike, body: bytes, sync: bool = True) -> None:
    """`body`, a newline and the SHA-256 of `body` (hex), written as atomic_write_bytes does: a
    build's private caches, whose damage read_sealed sees."""
    atomic_write_bytes(path, body + b"\n" + hashlib.sha256(body).hexdigest().encode(), sync=sync)


def read_sealed(path: str | os.PathLike) -> bytes | None:
    """The body of a file write_sealed wrote, or None when it cannot be read or its seal fails."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    body, _, seal = data.rpartition(b"\n")
    return body if hashlib.sha256(body).hexdigest().encode() == seal else None


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """atomic_write_bytes of `text` encoded (no newline translation: the same bytes everywhere)."""
    atomic_write_bytes(path, text.encode(encoding))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    """`obj` as JSON, indented by 2 with a trailing newline.  It is serialised before the
    temporary is made, so an object that cannot be leaves no file behind."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def sha256_file(path: str | os.PathLike) -> str:
    """The hex SHA-256 of a file's bytes, read in 1 MB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_BLOCK), b""):
            h.update(block)
    return h.hexdigest()


def file_version(st: os.stat_result) -> tuple[int, int, int, int, int]:
    """What names one version of a file for a cache key: device, inode, size, mtime and ctime.  A
    replaced file has a new inode, a file written in place a new ctime (which no tool can set
    back); size and mtime alone miss a same-size rewrite within the clock's tick."""
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns
