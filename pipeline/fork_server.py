"""The local pool's fork server, started before the build command imports the pipeline.

The pool's workers are forked from multiprocessing's fork server (pipeline.local_pool). Started
bare, it makes each worker import what every read needs (the adapters, the pipeline, scipy's
filters: 1.1 s, warm) after the pool starts, and the build command's own imports (0.9 s) come
before that. Started first with those modules preloaded, the server imports them on the other core
while this process imports its own, and every worker is forked with them loaded.

Only the standard library is imported here, so starting it costs this process nothing.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import threading
from collections.abc import Iterator

# what local_pool._worker_init loads in every worker; a module that fails to import is skipped
# by the server (the worker then imports it itself, as without a server)
PRELOAD = ("animgan.adapters", "animgan.pipeline.local_pool", "scipy.signal")


def start() -> bool:
    """Start the fork server with PRELOAD, once per process; whether this platform has one."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return False
    from multiprocessing import forkserver

    forkserver.set_forkserver_preload(list(PRELOAD))
    ensure_running()
    return True


def ensure_running() -> None:
    """multiprocessing's fork server (and its resource tracker) running, started deaf to Ctrl-C.

    A terminal's Ctrl-C reaches every process of the build; one arriving while the server
    starts up or imports PRELOAD printed a KeyboardInterrupt traceback from it (or "Fatal
    Python error" from its interpreter's start), though the build itself exits 130 with one
    line.  The build stops its workers itself (local_pool.run_inputs), so the server never
    needs the signal: it starts with SIGINT blocked, which it keeps (Python never unblocks a
    signal) and its workers inherit until they ignore it (local_pool._worker_init)."""
    from multiprocessing import forkserver, resource_tracker

    if threading.current_thread() is not threading.main_thread():  # signals belong to the main thread
        forkserver.ensure_running()
        return
    # the resource tracker first (the server's start starts it otherwise): it blocks SIGINT for
    # its own start and unblocks it after, which would undo the block below
    resource_tracker.ensure_running()
    with _sigint_blocked():
        forkserver.ensure_running()


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread for the block, and so in the processes started inside it
    (a signal mask is kept across fork and exec).  Blocked, not ignored: a Ctrl-C meanwhile is
    kept pending and raised here as the block ends (or taken by another thread), never lost."""
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
