"""`python -m animgan` and the `animgan` program."""

import signal


def _starting(signum, frame):
    raise SystemExit(130)  # Ctrl-C while the program starts: nothing done yet, exit quietly


def run() -> int:
    signal.signal(signal.SIGINT, _starting)
    from animgan.cli import main

    signal.signal(signal.SIGINT, signal.default_int_handler)  # main turns Ctrl-C into one line, exit 130
    return main()


if __name__ == "__main__":
    raise SystemExit(run())
