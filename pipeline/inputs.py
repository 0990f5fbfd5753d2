"""Which files a build reads: the paths named, folders walked in sorted order (hidden names
skipped, symlinked folders followed once), the files no adapter reads set aside, and a named
path that cannot be an input (missing, a FIFO, a device) refused before anything opens it."""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path

from animgan.adapters.base import adapter_for, printable
from animgan.pipeline.ingest import InputResult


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
                refused(p, "no such file or folder" if e.errno == errno.ENOENT else f"cannot open: {e.strerror}")
            )
            continue
        if stat.S_ISDIR(st.st_mode):
            for f in walk(p):
                (found if adapter_for(f) else ignored).append(f)
        elif stat.S_ISREG(st.st_mode):
            found.append(p)
        else:
            bad.append(refused(p, f"not a regular file ({file_kind(st.st_mode)}): only files and folders are read"))
    seen, unique = set(), []
    for f in found:
        key = os.path.realpath(f)
        if key not in seen:
            seen.add(key)
            unique.append(f)
    return unique, ignored, bad


def walk(root: Path) -> Iterator[Path]:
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


def file_kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
    ):
        if test(mode):
            return name
    return "not a file"


def refused(path: Path, why: str) -> InputResult:
    return InputResult(printable(str(path)), "", "?", "failed", error=f"{printable(str(path))}: {why}")
