"""Reading the shards into torch tensors, in clips per second, against pyarrow alone and against
what the trainer consumes.

The data: the sample corpus built once, its rows then repeated (fresh seq_ids) into a larger
shard set with `pipeline.shardio.write_shard_set` (the build's format and shard size).  Paths,
each best of N by wall clock (time.perf_counter), CPU time beside it:

  pyarrow_ceiling   pq.read_table(rotations, root_position) of every shard, the list columns
                    flattened to numpy (zero-copy where Arrow allows) and torch.from_numpy: the
                    least any reader can do (the reference)
  project_reader    model.data: schemas.manifest.read_table (SHA-256 and row counts checked
                    against the manifest) + clip_arrays + torch.from_numpy: the trainer's loading
  project_noverify  the same with verify=False: what the hash check costs
  rows_to_clips     pipeline.rows.table_to_clips: the Clip records the stages after ingest use
  dataloader        torch DataLoader over model.data.WindowDataset (T = TrainConfig.frames,
                    batch TrainConfig.batch_size, shuffled): windows served per second
  train_step        model.steps.train_step on those batches (C-GAN model: no pose embedding
                    needed; CPU, TrainConfig's default thread count): clips the trainer consumes
                    per second, so the reader's rate can be read against it

vs_ceiling = rate / pyarrow_ceiling's rate, for the four loading paths (the DataLoader and the
trainer serve windows from memory already loaded: a different quantity).  The STC model's loading also runs the pose embedding
over every frame (onnxruntime); that needs a trained embedding and is not timed here.
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
import time
import warnings
from pathlib import Path
from typing import Callable

from benchmarks.bench_bvh import best_time

REPEATS = {True: 3, False: 5}
REPLICAS = {True: 8, False: 40}  # copies of the built sample corpus's rows in the shard set
TRAIN_STEPS = {True: 4, False: 20}
COLUMNS = ["clips", "frames", "seconds", "clips_per_s", "frames_per_s", "MB_per_s", "vs_ceiling"]
FRAME_COLUMNS = ["rotations", "root_position"]
READ_PATHS = ("pyarrow_ceiling", "project_reader", "project_noverify", "rows_to_clips")


def interleaved(paths: list[tuple[str, Callable[[], tuple[int, int, int]]]], repeats: int) -> list[dict]:
    """Best of `repeats` per path, the paths taking turns in each round, so a change in the
    machine's load during the run weighs on every path alike.  A path that raises is a row with
    its error, not a crashed benchmark."""
    walls: dict[str, list[float]] = {case: [] for case, _ in paths}
    cpus: dict[str, list[float]] = {case: [] for case, _ in paths}
    result: dict[str, tuple[int, int, int]] = {}
    errors: dict[str, BaseException] = {}
    for _ in range(max(1, repeats)):
        for case, fn in paths:
            if case in errors:
                continue
            try:
                t, c, result[case] = best_time(fn, 1)
            except Exception as e:
                errors[case] = e
                continue
            walls[case].append(t)
            cpus[case].append(c)
    return [
        _failed(case, errors[case]) if case in errors else _row(case, min(walls[case]), min(cpus[case]), *result[case])
        for case, _ in paths
    ]


def make_shard_set(tmp: Path, replicas: int) -> Path:
    """Build the sample corpus, then write its rows `replicas` times (seq_id suffixed) as a shard set."""
    import pyarrow as pa

    from animgan.pipeline.build import build
    from animgan.pipeline.sample_corpus import write_corpus
    from animgan.pipeline.shardio import write_shard_set
    from animgan.schemas import manifest as mf

    write_corpus(tmp / "corpus", seed=0)
    build([tmp / "corpus"], tmp / "built", progress=False, workers=min(2, os.cpu_count() or 1))
    table = mf.read_table(tmp / "built")
    ids = table.column("seq_id").to_pylist()
    i = table.schema.get_field_index("seq_id")
    copies = [
        table.set_column(i, table.schema.field(i), pa.array([f"{s}-r{j}" for s in ids], pa.string()))
        for j in range(replicas)
    ]
    write_shard_set(tmp / "set", copies, {"stage": "bench_shards", "replicas": replicas})
    return tmp / "set"


# ------------------------------------------------------------------------------------- the paths
def _tensor(a):
    """torch.from_numpy without a copy; Arrow's zero-copy buffers are read-only, which torch
    warns about (nothing here writes to them)."""
    import torch

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.from_numpy(a)


def pyarrow_ceiling(out: Path) -> tuple[int, int, int]:
    """(clips, frames, float bytes): pyarrow only, no checks."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from animgan.schemas import manifest as mf

    table = pa.concat_tables([pq.read_table(p, columns=FRAME_COLUMNS) for p in mf.shard_paths(out)])
    tensors = [
        _tensor(table.column(c).combine_chunks().flatten().flatten().to_numpy(zero_copy_only=False))
        for c in FRAME_COLUMNS
    ]
    return table.num_rows, tensors[1].numel() // 3, sum(t.numel() * t.element_size() for t in tensors)


def project_reader(out: Path, verify: bool = True) -> tuple[int, int, int]:
    from animgan.model import data as mdata
    from animgan.schemas import manifest as mf

    table = mf.read_table(out, verify=verify, columns=mdata.COLUMNS)
    ca = mdata.clip_arrays(table)
    tensors = [_tensor(ca.rotations), _tensor(ca.root)]
    return len(ca), len(ca.root), sum(t.numel() * t.element_size() for t in tensors)


def rows_to_clips(out: Path) -> tuple[int, int, int]:
    from animgan.pipeline.rows import table_to_clips
    from animgan.schemas import manifest as mf

    clips = table_to_clips(mf.read_table(out))
    frames = sum(c.n_frames for c in clips)
    return len(clips), frames, sum(c.rotations.nbytes + c.root_position.nbytes for c in clips)


def _loader(out: Path, seed: int = 0):
    from torch.utils.data import DataLoader

    from animgan.model import data as mdata
    from animgan.model.config import TrainConfig
    from animgan.schemas import manifest as mf

    cfg = TrainConfig(model="cgan", seed=seed)
    table = mf.read_table(out, columns=mdata.COLUMNS)
    ca = mdata.clip_arrays(table)
    ds = mdata.WindowDataset(ca, cfg.frames, seed=seed)
    import torch

    gen = torch.Generator().manual_seed(seed)
    return cfg, ca, DataLoader(ds, batch_size=cfg.batch_size, shuffle=True, generator=gen, drop_last=True)


def dataloader_epoch(loader, frames: int) -> tuple[int, int, int]:
    n, nbytes = 0, 0
    for batch in loader:
        n += len(batch["rotations"])
        nbytes += batch["rotations"].numel() * 4 + batch["root"].numel() * 4
    return n, n * frames, nbytes


def train_rate(out: Path, steps: int) -> tuple[float, float, int, int]:
    """(seconds, CPU seconds, clips, frames) of `steps` train steps after one warm-up step."""
    import torch

    from animgan.model import data as mdata
    from animgan.model import steps as msteps
    from animgan.model.config import settle_config

    cfg, ca, loader = _loader(out)
    settle_config(cfg, mdata.pose_spread(ca), mdata.label_spread(ca))
    torch.set_num_threads(max(1, cfg.threads))
    g, d = msteps.build_networks(cfg, len(mdata.label_vocabulary(mdata.read_all(out))))
    opt_g, opt_d, _, _ = msteps.build_optimisers(cfg, g, d)
    gen = torch.Generator().manual_seed(cfg.seed)
    batches = []
    for b in loader:  # batches made beforehand: only the steps are timed
        batches.append(b)
        if len(batches) > steps:
            break
    if len(batches) < 2:
        raise ValueError(f"only {len(batches)} batch(es) of {cfg.batch_size}: too few clips")
    g.train(), d.train()
    msteps.train_step(batches[0], None, g, d, opt_g, opt_d, cfg, gen)  # warm-up (allocations)
    timed = batches[1:]
    c0, t0 = time.process_time(), time.perf_counter()
    for b in timed:
        msteps.train_step(b, None, g, d, opt_g, opt_d, cfg, gen)
    n = sum(len(b["rotations"]) for b in timed)
    return time.perf_counter() - t0, time.process_time() - c0, n, n * cfg.frames


def _row(case: str, seconds: float, cpu: float, clips: int, frames: int, nbytes: int) -> dict:
    return {
        "case": case,
        "clips": clips,
        "frames": frames,
        "seconds": seconds,
        "cpu_s": cpu,
        "clips_per_s": clips / seconds,
        "frames_per_s": frames / seconds,
        "MB_per_s": nbytes / 1e6 / seconds,
        "cpu_clips_per_s": clips / cpu if cpu else None,
    }


def _failed(case: str, e: BaseException | str) -> dict:
    why = e if isinstance(e, str) else f"{type(e).__name__}: {e}"
    return {"case": case, "clips_per_s": None, "clips_per_error": why, "error": why}


def run(quick: bool) -> list[dict]:
    repeats = REPEATS[quick]
    rows: list[dict] = []
    have_torch = importlib.util.find_spec("torch") is not None
    with tempfile.TemporaryDirectory(prefix="animgan-bench-shards-") as tmp:
        out = make_shard_set(Path(tmp), REPLICAS[quick])
        if not have_torch:
            return [
                _failed(c, "torch not installed (pip install 'animgan[train]')")
                for c in ("pyarrow_ceiling", "project_reader", "dataloader", "train_step")
            ]
        pyarrow_ceiling(out)  # warm the page cache and lazy imports before timing
        read_rows = interleaved(
            [
                ("pyarrow_ceiling", lambda: pyarrow_ceiling(out)),
                ("project_reader", lambda: project_reader(out, True)),
                ("project_noverify", lambda: project_reader(out, False)),
                ("rows_to_clips", lambda: rows_to_clips(out)),
            ],
            repeats,
        )
        rows += read_rows
        ceiling = read_rows[0]
        try:
            cfg, _, loader = _loader(out)
            t, c, (n, f, b) = best_time(lambda: dataloader_epoch(loader, cfg.frames), repeats)
            rows.append(
                {**_row("dataloader", t, c, n, f, b), "window_frames": cfg.frames, "batch_size": cfg.batch_size}
            )
        except Exception as e:
            rows.append(_failed("dataloader", e))
        try:
            t, c, n, f = train_rate(out, TRAIN_STEPS[quick])
            rows.append(
                {
                    **_row("train_step", t, c, n, f, 0),
                    "MB_per_s": None,
                    "steps": TRAIN_STEPS[quick],
                    "model": "cgan",
                    "device": "cpu",
                }
            )
        except Exception as e:
            rows.append(_failed("train_step", e))
    for r in rows:  # vs_ceiling for the loading paths only: the last two serve from memory
        if r["case"] in READ_PATHS and r.get("clips_per_s") and ceiling.get("clips_per_s"):
            r["vs_ceiling"] = r["clips_per_s"] / ceiling["clips_per_s"]
        r["load"] = [round(x, 2) for x in os.getloadavg()]
    return rows


def summarize(rows: list[dict]) -> dict:
    by = {r["case"]: r for r in rows}
    lines = []
    ceiling = by.get("pyarrow_ceiling", {})
    if ceiling.get("clips_per_s"):
        lines.append(
            f"shard set: {ceiling['clips']:,} clips, {ceiling['frames']:,} frames; pyarrow ceiling "
            f"{ceiling['clips_per_s']:,.0f} clips/s ({ceiling['MB_per_s']:,.0f} MB/s of float data)"
        )
    for case in ("project_reader", "project_noverify", "rows_to_clips", "dataloader", "train_step"):
        r = by.get(case)
        if r is None:
            continue
        if r.get("clips_per_s"):
            lines.append(
                f"{case:17s} {r['clips_per_s']:>12,.0f} clips/s"
                + (f"  ({r['vs_ceiling']:.2f} of the pyarrow ceiling)" if r.get("vs_ceiling") else "")
            )
        else:
            lines.append(f"{case:17s} n/a ({r.get('error')})")
    train, reader = by.get("train_step", {}), by.get("project_reader", {})
    if train.get("clips_per_s") and reader.get("clips_per_s"):
        lines.append(
            f"the reader loads {reader['clips_per_s'] / train['clips_per_s']:,.0f}x faster than the CPU "
            f"trainer consumes (loading is once per run; an epoch re-serves windows from memory)"
        )
    return {"lines": lines, **{f"{k}_clips_per_s": by[k].get("clips_per_s") for k in by}}
