"""The local executor of `animgan build`: a process pool (pebble's) that gives each input a time
limit, a memory bound and its own fate.  An input whose reader hangs past the limit, allocates
past its bound, or whose worker dies (a native crash, an out-of-memory kill), is reported
against that file and the build goes on.  A dead worker's input is tried once more before it is
reported, since a kill may have come from memory the other workers held.  Ctrl-C stops the pool
in order (BuildInterrupted): queued inputs are cancelled, the parts already written are kept.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import signal
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future, wait
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path

from pebble import ProcessExpired, ProcessPool

from animgan.adapters.base import Adapter, adapter_for, input_size, memory_bound, printable
from animgan.pipeline import fork_server, ingest
from animgan.pipeline.ingest import InputResult, Settings, process_input

# Per-input time limit unless --timeout sets one: generous, so only a hang reaches it (a long
# video on the CPU reads at ~30 frames/s: 10 min + 20 s per MB covers an hour of 1080p).
TIMEOUT_BASE_S = 600.0
TIMEOUT_PER_MB_S = 20.0
CRASH_RETRIES = 1
# Inputs handed to the pool at a time, per worker: enough that a worker never waits for its next
# input, few enough that the pool's queue (and each completion's bookkeeping) stays small
# however many inputs a build has.
IN_FLIGHT_PER_WORKER = 2


def _worker_init(environ: dict[str, str]) -> None:
    """A pool worker: the build's environment (forkserver children inherit the fork server's,
    from whenever it started: a model found through $ANIMGAN_LIFTER must be the one the build
    hashed); leave Ctrl-C to the build, which stops the workers in order (see run_inputs); load
    what every read needs before any input's memory bound applies, so the bound measures the
    input, not the imports (the adapters, scipy's filters) or OpenBLAS's per-thread buffers
    (which abort the process when they cannot be allocated later)."""
    os.environ.clear()
    os.environ.update(environ)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # the fork server started with SIGINT blocked (fork_server.ensure_running); ignored now, it
    # can be unblocked: a Ctrl-C pending since is dropped, and the worker's own children (the
    # C3D reader's) start with the usual mask
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    import numpy as np
    import scipy.signal  # noqa: F401  (ops.resample imports it lazily)

    from animgan.adapters.base import adapters

    adapters()
    a = np.ones((256, 256))
    a @ a


def memory_limit(
    path: str, max_memory_mb: float | None, size: int | None = None, adapter: Adapter | None = None
) -> int:
    """The peak memory (bytes above the worker's own) one input may take: `max_memory_mb` if
    given (0: none), else its adapter's bound from the input's whole size (`size`, else
    adapters.base.input_size: an OpenPose clip is its folder's frame files, not the first one;
    adapters.base.memory_bound: 512 MiB + 16 x the size)."""
    if max_memory_mb is not None:
        return int(max_memory_mb * 2**20)
    adapter = adapter or adapter_for(Path(path))
    if size is None:
        size = input_size(adapter, Path(path))
    return (adapter.memory if adapter is not None and adapter.memory else memory_bound)(size)


def _vm_data() -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmData:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def bounded(
    work: Callable[[str, Settings, str], InputResult], limit: int, path: str, settings: Settings, parts_dir: str
) -> InputResult:
    """`work` under a data-segment limit of `limit` bytes above what the worker holds now
    (RLIMIT_DATA: heap and private writable mappings, not code or shared libraries), so an
    allocation past it fails as MemoryError in this input alone.  Linux; elsewhere unbounded."""
    try:
        import resource
    except ImportError:
        return work(path, settings, parts_dir)
    now = _vm_data()
    if not limit or now is None:
        return work(path, settings, parts_dir)
    soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
    cap = now + limit
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_DATA, (cap, hard))
    ingest.MEMORY_BOUND[0] = limit
    try:
        return work(path, settings, parts_dir)
    finally:
        ingest.MEMORY_BOUND[0] = 0
        resource.setrlimit(resource.RLIMIT_DATA, (soft, hard))


def _progress(it, total, desc, enabled):
    if not enabled:
        return it
    from tqdm import tqdm

    return tqdm(it, total=total, desc=desc, unit="file")


def input_timeout(path: str, timeout_s: float | None, size: int | None = None) -> float | None:
    """The time limit of one input: `timeout_s` if given (0: none), else by its whole size
    (`size`, else adapters.base.input_size, as memory_limit)."""
    if timeout_s is not None:
        return float(timeout_s) or None
    if size is None:
        size = input_size(adapter_for(Path(path)), Path(path))
    return TIMEOUT_BASE_S + TIMEOUT_PER_MB_S * size / 2**20


def _lost(path: str, why: str) -> InputResult:
    """An input whose worker gave no result: a failure against the file (not cached in the parts,
    so the next build tries it again, perhaps with a longer --timeout)."""
    adapter = adapter_for(Path(path))
    return InputResult(
        printable(path), "", adapter.name if adapter else "?", "failed", error=f"{printable(path)}: {why}"
    )


def _death(e: ProcessExpired) -> str:
    code = getattr(e, "exitcode", None)
    if isinstance(code, int) and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        how = f"killed by {name}" + (" (out of memory?)" if -code == signal.SIGKILL else "")
    else:
        how = f"exit code {code}"
    return (
        f"the worker reading this file died ({how}), {CRASH_RETRIES + 1} times; a native crash in a reader, or memory"
    )


class BuildInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped the build; the parts of the inputs read so far are kept."""

    def __init__(self, done: int, total: int):
        super().__init__(f"{done} of {total} input(s) were read and are kept")
        self.done, self.total = done, total


INTERRUPT_GRACE_S = 3.0  # running inputs get this long to finish after Ctrl-C, then are killed


def run_inputs(
    files: list[Path],
    settings: Settings,
    parts_dir: Path,
    workers: int,
    progress: bool,
    timeout_s: float | None = None,
    work: Callable[[str, Settings, str], InputResult] = process_input,
    max_memory_mb: float | None = None,
    keep: Workers | None = None,
) -> list[InputResult]:
    """Every input through `work` (process_input), in worker processes (`workers` = 0: in this
    process, for debugging: no time limit, memory bound or crash isolation).  Results in input
    order.  Ctrl-C cancels what has not started, gives running inputs INTERRUPT_GRACE_S to finish
    (a second Ctrl-C: none), then raises BuildInterrupted.  With `keep`, the pool is started in
    it and left running for the build's later work (keep.close() ends it)."""
    args = [str(f) for f in files]
    if not args:
        return []
    if workers <= 0:
        done: list[InputResult] = []
        try:
            for r in _progress((work(a, settings, str(parts_dir)) for a in args), len(args), "ingest", progress):
                done.append(r)
        except KeyboardInterrupt:
            raise BuildInterrupted(len(done), len(args)) from None
        return done
    results: list[InputResult | None] = [None] * len(args)
    bar = _progress(None, len(args), "ingest", progress) if progress else None
    n_workers = min(workers, len(args))
    w = keep or Workers(n_workers)  # its own, closed here, unless the caller keeps them
    pool = w.start(n_workers)
    # the futures in flight, and those done (each pushed once by its callback, in a pool thread):
    # a completion costs O(1), not a wait over every pending future
    pending: dict[Future, tuple[int, int]] = {}
    done_q: queue.SimpleQueue[Future] = queue.SimpleQueue()
    upcoming = iter(range(len(args)))

    def submit(k: int, attempt: int) -> None:
        # the adapter and the input's whole size (a folder of frame files), once for both bounds
        adapter = adapter_for(Path(args[k])) if None in (timeout_s, max_memory_mb) else None
        size = input_size(adapter, Path(args[k])) if None in (timeout_s, max_memory_mb) else 0
        limit = input_timeout(args[k], timeout_s, size)
        job = (work, memory_limit(args[k], max_memory_mb, size, adapter), args[k], settings, str(parts_dir))
        fut = pool.schedule(bounded, args=job, timeout=limit)
        pending[fut] = (k, attempt)
        fut.add_done_callback(done_q.put)

    def top_up() -> None:
        while len(pending) < IN_FLIGHT_PER_WORKER * n_workers:
            k = next(upcoming, None)
            if k is None:
                return
            submit(k, 0)

    def settle(fut: Future, k: int, attempt: int) -> None:
        try:
            results[k] = fut.result()
        except FutureTimeout:
            limit = input_timeout(args[k], timeout_s)
            results[k] = _lost(
                args[k],
                f"no result after {limit:.0f} s: the reader hung or is too slow (--timeout sets the limit per input)",
            )
        except ProcessExpired as e:
            if attempt < CRASH_RETRIES:
                submit(k, attempt + 1)
                return
            results[k] = _lost(args[k], _death(e))
        if bar is not None:
            bar.update(1)

    finished = False
    try:
        top_up()
        while pending:
            fut = done_q.get()
            settle(fut, *pending.pop(fut))
            top_up()
        finished = True
    except KeyboardInterrupt:
        _wind_down(pool, pending, results)
        raise BuildInterrupted(sum(r is not None for r in results), len(args)) from None
    finally:
        if bar is not None:
            bar.close()
        if not finished:
            w.stop()
        elif keep is None:  # no work left: let every worker exit (stopping one still starting up
            w.close()  # makes it print a traceback: its semaphores are already gone)
    return results  # type: ignore[return-value]


class Workers:
    """The build's worker processes, started by the first run_inputs that needs them and kept
    for the whole-build work that splits into independent pieces (the near-duplicate check:
    pipeline.row_plan), so that work runs on every worker instead of in this process alone.
    A piece whose worker fails is done again here: pieces are pure, so the answer is the same."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.pool: ProcessPool | None = None

    def start(self, n: int) -> ProcessPool:
        if self.pool is None:
            # forkserver, not fork: forking a process that runs threads (Ray, onnxruntime, torch)
            # can leave a child holding a dead thread's lock; the workers then die (seen with Ray).
            forkserver = "forkserver" in multiprocessing.get_all_start_methods()
            if forkserver:
                fork_server.ensure_running()  # deaf to Ctrl-C from its start, where the build did not start it
            ctx = multiprocessing.get_context("forkserver" if forkserver else "spawn")
            self.size = n
            with _ctrl_c_deferred():
                self.pool = ProcessPool(
                    max_workers=n, context=ctx, initializer=_worker_init, initargs=(dict(os.environ),)
                )
                self.pool.active  # noqa: B018  (pebble starts a pool's workers on its first use: here)
        return self.pool

    @property
    def running(self) -> bool:
        return self.pool is not None and self.pool.active

    def map(self, fn: Callable, tasks: list[tuple]) -> list:
        """[fn(*t) for t in tasks], the tasks spread over the workers."""
        assert self.pool is not None
        futures = [self.pool.schedule(fn, args=t) for t in tasks]
        out = []
        for fut, t in zip(futures, tasks):
            try:
                out.append(fut.result())
            except Exception:  # a dead worker, or an error: here it is retried, or raised as it is
                out.append(fn(*t))
        return out

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool.join()
            self.pool = None

    def stop(self) -> None:
        if self.pool is not None:
            self.pool.stop()
            self.pool.join()
            self.pool = None


@contextlib.contextmanager
def _ctrl_c_deferred() -> Iterator[None]:
    """Ctrl-C during the block raised as it ends.  A pool interrupted while it starts a worker
    loses track of it, and the worker, still reading its start-up state from the pipe, finds
    the pool's semaphores gone and prints a traceback.  Not where signals cannot be set (not
    the main thread), which never sees Ctrl-C anyway."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught and callable(previous):  # the handler that was in place answers it (the CLI's raises)
        previous(signal.SIGINT, None)
    elif caught and previous != signal.SIG_IGN:
        raise KeyboardInterrupt


@contextlib.contextmanager
def kept_workers(size: int) -> Iterator[Workers]:
    """Workers for a build (none start until run_inputs needs them; size 0: never): closed when
    the block ends, stopped at once if it raises (Ctrl-C)."""
    w = Workers(size)
    try:
        yield w
    except BaseException:
        w.stop()
        raise
    w.close()


def _wind_down(pool: ProcessPool, pending: dict[Future, tuple[int, int]], results: list) -> None:
    """After Ctrl-C: cancel queued inputs, let running ones finish within the grace time (inputs
    not yet handed to the pool never start)."""
    for fut in pending:
        fut.cancel()  # a queued input never starts; a running one is not cancelled
    running = [f for f in pending if not f.cancelled()]
    try:
        finished, _ = wait(running, timeout=INTERRUPT_GRACE_S)
    except KeyboardInterrupt:  # a second Ctrl-C: no grace
        finished = set()
    for fut in finished:
        k, _ = pending[fut]
        try:
            results[k] = fut.result(timeout=0)
        except Exception:
            pass
