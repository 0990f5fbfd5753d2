"""`python -m animgan` and the `animgan` program."""

import gc
import signal


def _starting(signum, frame):
    raise SystemExit(130)  # Ctrl-C while the program starts: nothing done yet, exit quietly


def run() -> int:
    signal.signal(signal.SIGINT, _starting)
    from animgan.cli import main

    signal.signal(signal.SIGINT, signal.default_int_handler)  # main turns Ctrl-C into one line, exit 130
    code = main()
    # The command is done: the collector need not walk the heap once more as the interpreter
    # exits (0.15 of the 0.22 s a build's exit took, measured); objects are still freed, and
    # atexit and weakref.finalize callbacks still run.
    gc.freeze()
    return code


if __name__ == "__main__":
    raise SystemExit(run())
