"""The `animgan` commands, one module each (`animgan.cli.COMMANDS` lists them): `add_arguments(p)`
declares the command's options on its argparse parser and `run(a)` does the work and returns the
exit status.  A module imports what its work needs inside `run`, so that `animgan CMD --help`
loads nothing heavy."""


class UsageError(Exception):
    """Bad arguments or a request that cannot be met as asked: exit 2."""


class Interrupted(Exception):
    """Ctrl-C, with what was kept: exit 130."""


def add_force(p) -> None:
    p.add_argument("--force", action="store_true", help="replace the output file if it exists")


def check_new_file(path: str, force: bool) -> None:
    """An export never replaces a file unless asked: it may be someone's own (UsageError)."""
    import os

    if os.path.lexists(path) and not force:
        raise UsageError(f"{path}: exists; choose another name, or pass --force to replace it")
    if os.path.isdir(path):
        raise UsageError(f"{path}: is a folder; give a file name")


def existing_folder(path, what: str = "folder") -> None:
    """A data set or run folder named on the command line must exist: say so, rather than that
    the manifest inside it is missing (FileNotFoundError: exit 1, one line).  A near name beside
    it is offered, as for a mistyped option."""
    import difflib
    import errno
    from pathlib import Path

    folder = Path(path)
    if folder.exists():
        return
    parent = folder.parent
    try:
        names = [p.name for p in parent.iterdir() if p.is_dir()] if parent.is_dir() else []
    except OSError:
        names = []
    close = difflib.get_close_matches(folder.name, names, n=1)
    hint = f" (did you mean {parent / close[0]}?)" if close else ""
    raise FileNotFoundError(errno.ENOENT, f"no such {what}{hint}", str(path))
