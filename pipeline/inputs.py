"""Which files a build reads: the paths named, folders walked in sorted order (hidden names
skipped), the files no adapter reads set aside, and what cannot be an input refused by name
before anything opens it.

Inputs stay inside the roots named on the command line: in a folder, a link whose target leaves
its root is reported and not read (`follow_links`: read, as `animgan build --follow-links`
asks), and a link into the build's output folder is never read, whatever the setting.  Links
inside the root are followed, each real folder once, so a cycle ends.  A special file (FIFO,
socket, device) or a dangling link in a folder is reported with the reason, never opened; so is
a named path that is missing or not a file or folder.  All of these are failures of the build
(report.json: failures; `--strict` exits 1 on them): each is a name in the inputs whose data
the build did not read."""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Iterable
from pathlib import Path

from animgan.adapters.base import adapter_for, printable
from animgan.pipeline.ingest import InputResult


def list_inputs(
    paths: Iterable[str | Path], out: str | Path | None = None, follow_links: bool = False
) -> tuple[list[Path], list[Path], list[InputResult]]:
    """The inputs (unique, in order), the files found in folders that no adapter reads, and what
    cannot be an input, as failures: named paths that are missing, special or inside `out`, and
    the folder entries the module docstring lists.  `out`: the build's output folder, never
    read; `follow_links`: a folder's links may leave their input root.

    A file named on its own is always an input, so one no adapter reads is a failure with its
    reason; a folder's other files (READMEs, description tables beside the takes) are only
    listed as ignored.  Nothing that is not a regular file is ever opened: opening a FIFO would
    block the build."""
    follow = follow_links
    out_real = os.path.realpath(out) if out is not None else None
    found: list[Path] = []
    ignored: list[Path] = []
    bad: list[InputResult] = []
    for p in map(Path, paths):
        why, is_dir = named_refusal(p, out_real)
        if why:
            bad.append(refused(p, why))
        elif is_dir:
            files, skipped = walk(p, out_real, follow)
            for f in files:
                (found if adapter_for(f) else ignored).append(f)
            bad += skipped
        else:
            found.append(p)
    seen, unique = set(), []
    for f in found:
        key = os.path.realpath(f)
        if key not in seen:
            seen.add(key)
            unique.append(f)
    return unique, ignored, bad


def named_refusal(p: Path, out_real: str | None = None) -> tuple[str | None, bool]:
    """(why the path named cannot be an input, or None; whether it is a folder)."""
    try:
        st = os.stat(p)
    except OSError as e:
        return ("no such file or folder" if e.errno == errno.ENOENT else f"cannot open: {e.strerror}"), False
    if out_real is not None and _inside(os.path.realpath(p), out_real):
        return "inside the build's output folder: the build never reads its own files", False
    if stat.S_ISDIR(st.st_mode) or stat.S_ISREG(st.st_mode):
        return None, stat.S_ISDIR(st.st_mode)
    return f"not a regular file ({file_kind(st.st_mode)}): only files and folders are read", False


def nothing_to_read(paths: Iterable[str | Path], out: str | Path | None = None) -> str | None:
    """One line when not one path named can be an input (all missing, special, inside OUT):
    building on would make an empty data set of a typo (and empty a rebuilt one)."""
    out_real = os.path.realpath(out) if out is not None else None
    whys = [(printable(str(p)), named_refusal(Path(p), out_real)[0]) for p in paths]
    if not whys or any(why is None for _, why in whys):
        return None
    shown = "; ".join(f"{p}: {why}" for p, why in whys[:3]) + (f"; {len(whys) - 3} more" if len(whys) > 3 else "")
    return f"nothing to build: no input named can be read ({shown})"


def walk(root: Path, out_real: str | None = None, follow_links: bool = False) -> tuple[list[Path], list[InputResult]]:
    """The regular files under `root` in sorted order (hidden names skipped; each real folder
    once, so a link cycle ends), and the entries not read, as failures with the reason (see the
    module docstring).  `out_real`: the output folder's real path."""
    root_real = os.path.realpath(root)
    out_id = _folder_id(out_real) if out_real is not None else None
    seen: set[tuple[int, int]] = set()
    files: list[Path] = []
    skipped: list[InputResult] = []
    stack = [Path(root)]
    while stack:
        folder = stack.pop()
        try:
            st = os.stat(folder)
        except OSError:  # gone since its parent was listed
            continue
        here = (st.st_dev, st.st_ino)
        if here in seen or here == out_id:  # OUT as a real folder of an input: outdir refuses that first
            continue
        seen.add(here)
        try:
            with os.scandir(folder) as it:
                entries = sorted((e for e in it if not e.name.startswith(".")), key=lambda e: e.name)
        except OSError as err:
            skipped.append(refused(folder, f"cannot list this folder ({err.strerror}): not read"))
            continue
        subfolders = []
        for entry in entries:
            kind, why = _entry(entry, root, root_real, out_real, follow_links)
            if kind == "folder":
                subfolders.append(Path(entry.path))
            elif kind == "file":
                files.append(Path(entry.path))
            elif why:
                skipped.append(refused(Path(entry.path), why))
        stack.extend(reversed(subfolders))  # depth first, in name order
    return sorted(files), sorted(skipped, key=lambda r: r.path)


def _entry(
    e: os.DirEntry, root: Path, root_real: str, out_real: str | None, follow_links: bool
) -> tuple[str, str | None]:
    """What a folder entry is to the walk: ("folder" | "file", None) or ("skip", why)."""
    try:
        if e.is_symlink():
            return _link(Path(e.path), root, root_real, out_real, follow_links)
        if e.is_dir(follow_symlinks=False):
            return "folder", None
        if e.is_file(follow_symlinks=False):
            return "file", None
        mode = e.stat(follow_symlinks=False).st_mode
    except OSError:  # gone since the folder was listed
        return "skip", None
    return "skip", f"not a regular file ({file_kind(mode)}): skipped, never opened"


def _link(link: Path, root: Path, root_real: str, out_real: str | None, follow_links: bool) -> tuple[str, str | None]:
    """A link in a folder: followed only to a file or folder inside the root (anywhere with
    `follow_links`), never into OUT; else skipped with the reason, naming where it points."""
    try:
        st = os.stat(link)
    except OSError as e:
        if e.errno == errno.ENOENT:
            return "skip", f"a dangling link (to {printable(os.readlink(link))}): nothing to read"
        return "skip", f"a link that cannot be followed ({e.strerror}): not read"
    target = os.path.realpath(link)
    if out_real is not None and _inside(target, out_real):
        return "skip", f"a link into the build's output folder ({printable(target)}): never read"
    if not follow_links and not _inside(target, root_real):
        return "skip", (
            f"a link to {printable(target)}, outside the input folder {printable(str(root))}: "
            "not read (--follow-links reads it)"
        )
    if stat.S_ISDIR(st.st_mode):
        return "folder", None
    if stat.S_ISREG(st.st_mode):
        return "file", None
    return "skip", f"a link to {file_kind(st.st_mode)} ({printable(target)}): skipped, never opened"


def _inside(path: str, folder: str) -> bool:
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def _folder_id(path: str) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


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
