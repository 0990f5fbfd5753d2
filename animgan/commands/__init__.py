"""The `animgan` commands, one module each (`animgan.cli.COMMANDS` lists them): `add_arguments(p)`
declares the command's options on its argparse parser and `run(a)` does the work and returns the
exit status.  A module imports what its work needs inside `run`, so that `animgan CMD --help`
loads nothing heavy."""


class UsageError(Exception):
    """Bad arguments or a request that cannot be met as asked: exit 2."""


class Interrupted(Exception):
    """Ctrl-C, with what was kept: exit 130."""
