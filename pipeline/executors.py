"""Running the per-input work of `animgan build` on Ray (`animgan build --executor ray`).

Each input is one Ray task calling the same `ingest.process_input` a local build runs, so a Ray
build writes the same parts and (assembled in input order by `build.assemble`) the same shards
as a local one, whatever the scheduling.

Storage: workers write their parts to `parts_dir` (OUT/.parts/) and the driver then reads them,
so on a real cluster OUT must be a path every node sees the same way (NFS, Lustre, a mounted
bucket...); the inputs too.  A part the driver cannot see after its task succeeded is reported
as that, not as a missing-file crash in assembly.  The workers must also have animgan installed
(same version) - e.g. a cluster image, or `ray.init(runtime_env=...)` done by the caller before
the build, which this function then reuses.

Heavy adapters (video pose estimation: onnxruntime sessions that are slow to create and may want
a GPU) can ask for a pool of Ray actors instead of tasks: an actor is a long-lived worker process,
so whatever the adapter caches per process (video_pose keeps its InferenceSessions in an
lru_cache) is built once per actor rather than once per file.  An adapter declares it with a
module attribute next to its `ADAPTER`:

    RAY_ACTOR = {"num_cpus": 2, "gpu": True}     # gpu: ask for one GPU per actor when the cluster has any

or with `mark_heavy("video", num_cpus=2)` from code.  Files of other adapters run as plain tasks.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from animgan.adapters.base import Adapter, adapter_for
from animgan.pipeline.ingest import InputResult, Settings, process_input
from animgan.pipeline.parts import PART_SUFFIX

INSTALL_HINT = "the Ray executor needs Ray: pip install 'animgan[ray]'"
TASK_RETRIES = 1  # a worker that died (OOM kill, segfault) is retried once, then reported


@dataclass(frozen=True)
class ActorSpec:
    """Resources of one actor of a heavy adapter's pool."""

    num_cpus: float = 1.0
    gpu: bool = True  # one GPU per actor when the cluster has GPUs, else CPU only
    max_actors: int | None = None  # None: as many as the cluster's CPUs (or GPUs) allow


_HEAVY: dict[str, ActorSpec] = {}


def mark_heavy(adapter_name: str, **spec: Any) -> ActorSpec:
    """Run `adapter_name`'s files in an actor pool (see the module docstring)."""
    _HEAVY[adapter_name] = ActorSpec(**spec)
    return _HEAVY[adapter_name]


def actor_spec(adapter: Adapter | None) -> ActorSpec | None:
    """The actor pool an adapter asked for, or None for plain tasks."""
    if adapter is None:
        return None
    if adapter.name in _HEAVY:
        return _HEAVY[adapter.name]
    if getattr(adapter, "heavy", False):  # a future Adapter.heavy field
        return ActorSpec()
    module = sys.modules.get(getattr(adapter.read, "__module__", ""), None)
    declared = getattr(module, "RAY_ACTOR", None)
    if declared:
        return ActorSpec(**declared) if isinstance(declared, dict) else ActorSpec()
    return None


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ImportError(INSTALL_HINT) from None
    return ray


def _crashed(path: str, error: BaseException) -> InputResult:
    """A task whose worker died: reported against the file like any other failure."""
    reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return InputResult(
        path,
        "",
        "?",
        "failed",
        error=f"{path}: worker died processing this file ({type(error).__name__}: {reason[:300]})",
    )


class _Worker:
    """The body of a heavy adapter's actor: same `process_input`, one long-lived process."""

    def process(self, index: int, path: str, settings: Settings, parts_dir: str) -> tuple[int, InputResult]:
        return index, process_input(path, settings, parts_dir)


def _pool_size(spec: ActorSpec, n_files: int, resources: dict[str, float], use_gpu: bool) -> int:
    by_cpu = int(resources.get("CPU", 1) // max(spec.num_cpus, 1e-9)) or 1
    n = min(n_files, by_cpu, int(resources.get("GPU", 0)) if use_gpu else by_cpu)
    return max(1, min(n, spec.max_actors) if spec.max_actors else n)


def _start_actor_pools(
    ray, groups: dict[ActorSpec, list[int]], args: list[str], settings: Settings, parts_dir: str
) -> tuple[dict[Any, int], dict[Any, Any]]:
    """Submit each heavy group to its own pool; returns {ref: file index} and {ref: its actor}."""
    refs: dict[Any, int] = {}
    owner: dict[Any, Any] = {}
    resources = ray.cluster_resources()
    cls = ray.remote(_Worker)
    for spec, indices in groups.items():
        use_gpu = spec.gpu and resources.get("GPU", 0) >= 1
        size = _pool_size(spec, len(indices), resources, use_gpu)
        pool = [
            cls.options(
                num_cpus=spec.num_cpus,
                num_gpus=1 if use_gpu else 0,
                max_restarts=TASK_RETRIES,
                max_task_retries=TASK_RETRIES,
            ).remote()
            for _ in range(size)
        ]
        # round-robin: an actor runs its calls one after another, so each queue stays short
        for k, i in enumerate(indices):
            ref = pool[k % size].process.remote(i, args[i], settings, parts_dir)
            refs[ref], owner[ref] = i, pool[k % size]
    return refs, owner


def _collect(
    ray, refs: dict[Any, int], owner: dict[Any, Any], args: list[str], on_done: Callable[[], None]
) -> list[InputResult | None]:
    """Wait for every ref; result i is file i's (input order, not completion order).  An actor is
    killed as soon as its last file is done: it holds its CPUs (or GPU) while it lives, and tasks
    still queued may need them."""
    out: list[InputResult | None] = [None] * len(args)
    left: dict[Any, int] = {}
    for actor in owner.values():
        left[actor] = left.get(actor, 0) + 1
    pending = list(refs)
    while pending:
        # block for one, then take whatever else is ready without waiting (one wait per file
        # would be quadratic in the number of files)
        done, pending = ray.wait(pending, num_returns=1)
        if pending:
            more, pending = ray.wait(pending, num_returns=len(pending), timeout=0)
            done += more
        for ref in done:
            i = refs[ref]
            try:
                value = ray.get(ref)
                out[i] = value[1] if isinstance(value, tuple) else value
            except ray.exceptions.RayError as e:  # worker or actor died, object lost: one file's failure
                out[i] = _crashed(args[i], e)
            if ref in owner:
                actor = owner[ref]
                left[actor] -= 1
                if not left[actor]:
                    ray.kill(actor)
            on_done()
    return out


def _check_parts_visible(results: list[InputResult], settings: Settings, parts_dir: Path) -> None:
    missing = [
        r.path for r in results if r.status == "ok" and r.clips and not (parts_dir / f"{r.part}{PART_SUFFIX}").is_file()
    ]
    if missing:
        raise RuntimeError(
            f"{len(missing)} part file(s) written by Ray workers are not visible from the driver under "
            f"{parts_dir} (first: {missing[0]}): on a cluster, the output folder must be on storage every "
            "node shares (a shared filesystem path)"
        )


def run_inputs_ray(
    files: list[Path],
    settings: Settings,
    parts_dir: Path,
    address: str | None = None,
    progress: bool = True,
    num_cpus: int | None = None,
) -> list[InputResult]:
    """`local_pool.run_inputs` on Ray: one task per input (an actor pool for heavy adapters), results
    in input order.  Connects to `address` when given, else starts a local Ray with `num_cpus`;
    an already initialised Ray (the caller's) is used as it is.  Only a Ray started here is shut
    down here."""
    ray = _import_ray()
    args = [str(f) for f in files]
    parts = str(Path(parts_dir).resolve())  # workers may run in another working directory
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
        started = True
    owner: dict[Any, Any] = {}
    bar = None
    try:
        task = ray.remote(process_input).options(num_cpus=1, max_retries=TASK_RETRIES)
        heavy: dict[ActorSpec, list[int]] = {}
        refs: dict[Any, int] = {}
        for i, a in enumerate(args):
            spec = actor_spec(adapter_for(Path(a)))
            if spec is None:
                refs[task.remote(a, settings, parts)] = i
            else:
                heavy.setdefault(spec, []).append(i)
        if heavy:
            actor_refs, owner = _start_actor_pools(ray, heavy, args, settings, parts)
            refs.update(actor_refs)
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(args), desc="ingest (ray)", unit="file")
        results = _collect(ray, refs, owner, args, bar.update if bar else lambda: None)
    finally:
        if bar is not None:
            bar.close()
        for actor in set(owner.values()):  # after an interrupt; killing a dead actor is a no-op
            ray.kill(actor)
        if started:
            ray.shutdown()
    lost = [args[i] for i, r in enumerate(results) if r is None]
    if lost:  # every ref is waited for, so this is a bug here, never a file's fault
        raise RuntimeError(f"no result for {len(lost)} input(s), first {lost[0]}")
    out = [r for r in results if r is not None]
    _check_parts_visible(out, settings, Path(parts))
    return out
