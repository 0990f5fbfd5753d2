"""The local pool's fork server, started before the build command imports the pipeline.

The pool's workers are forked from multiprocessing's fork server (pipeline.local_pool). Started
bare, it makes each worker import what every read needs (the adapters, the pipeline, scipy's
filters: 1.1 s, warm) after the pool starts, and the build command's own imports (0.9 s) come
before that. Started first with those modules preloaded, the server imports them on the other core
while this process imports its own, and every worker is forked with them loaded.

Only the standard library is imported here, so starting it costs this process nothing.
"""

from __future__ import annotations

import multiprocessing

# what local_pool._worker_init loads in every worker; a module that fails to import is skipped
# by the server (the worker then imports it itself, as without a server)
PRELOAD = ("animgan.adapters", "animgan.pipeline.local_pool", "scipy.signal")


def start() -> bool:
    """Start the fork server with PRELOAD, once per process; whether this platform has one."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return False
    from multiprocessing import forkserver

    forkserver.set_forkserver_preload(list(PRELOAD))
    forkserver.ensure_running()
    return True
