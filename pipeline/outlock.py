"""One writer per output folder: an advisory lock held for a whole build.

`flock` on OUT/.lock: the kernel drops it when its holder dies however it dies (SIGKILL, a power
cut of a local disk), so a killed build never leaves a lock to clean up by hand.  The file keeps
the holder's pid and host only for the message a second build prints; the file itself is never
deleted (deleting it would let two builds lock two different files of one name).  On network
filesystems flock is only as good as the filesystem's lock support (NFSv4 and Lustre have it).
"""

from __future__ import annotations

import errno
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

LOCK = ".lock"


class OutBusy(RuntimeError):
    """Another live process holds the output folder."""


class OutUnusable(RuntimeError):
    """The output folder cannot be written (a file, read-only, no permission)."""


def prepare(out: Path) -> None:
    """Create OUT, or say in one line why it cannot be a build's output folder."""
    if out.exists() and not out.is_dir():
        raise OutUnusable(f"{out}: exists and is not a folder; the build writes a folder there")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutUnusable(f"{out}: cannot create the output folder: {e.strerror}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutUnusable(
            f"{out}: not writable ({'read-only file system' if _read_only(out) else 'permission denied'})"
        )


def _read_only(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def holder(out: Path) -> str:
    try:
        return (Path(out) / LOCK).read_text().strip() or "?"
    except OSError:
        return "?"


@contextmanager
def hold(out: Path, wait: bool = False) -> Iterator[None]:
    """Hold OUT's lock for the block; raise OutBusy at once (or wait, with `wait`) when another
    process holds it."""
    import fcntl

    path = Path(out) / LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise OutUnusable(f"{out}: cannot create its lock file: {e.strerror}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise
            raise OutBusy(
                f"{out} is being built by another process ({holder(out)}): wait for it to finish, or pass --wait"
            ) from None
        os.ftruncate(fd, 0)
        os.write(
            fd, f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode()
        )
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
