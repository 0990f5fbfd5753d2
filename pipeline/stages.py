"""The stages after ingest: pose embedding, augmentation, hard negatives, main joints.

Each stage reads shards and writes its own output under OUT/<stage>/ with a small JSON record of
what it was run on (a key over its inputs and settings).  A stage whose key matches its record is
not run again, so `animgan build` resumes after a kill and an unchanged data set is a no-op.
Every stage is deterministic for a given seed.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from animgan.core.files import atomic_path, atomic_write_bytes, atomic_write_json, sha256_file
from animgan.schemas import manifest as mf

EMBEDDING_DIR = "embedding"
# Arrow IPC (Feather v2), not Parquet: a side table with its own schema stays out of a recursive
# *.parquet glob over OUT, which then finds clips only (pandas.read_feather, polars.read_ipc).
MAIN_JOINTS_FILE = Path("main_joints") / "main_joints.arrow"
USER_MAIN_JOINTS_FILE = Path("main_joints") / "main_joints.parquet"  # a user's own weights file
STAGE_FILE = mf.STAGE_RECORD


class StageSkipped(RuntimeError):
    """A stage cannot run here (e.g. torch missing); the build goes on without it."""


@dataclass
class StageSettings:
    seed: int = 0
    embedding_poses: int = 1_000_000
    embedding_epochs: int | None = None  # None: the embedding's own budget (EmbeddingConfig.steps)
    embedding_model: str | None = None  # use this ONNX instead of training one


def _key(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _record(folder: Path) -> dict | None:
    f = folder / STAGE_FILE
    try:
        return json.loads(f.read_text()) if f.is_file() else None
    except json.JSONDecodeError:
        return None


def embedding_stage(out: Path, st: StageSettings, progress: bool = True) -> dict:
    """Train (or reuse) the pose embedding on the train split's real poses; returns its record."""
    from animgan.pipeline import embedding as emb
    from animgan.pipeline.rows import table_to_clips

    out = Path(out)
    folder = out / EMBEDDING_DIR
    if st.embedding_model:
        emb.Embedder(st.embedding_model)  # refuses a file that is not a model
        return {"model": str(Path(st.embedding_model).resolve()), "trained": False}
    table = mf.read_table(out)
    ids = sorted(table.column("seq_id").to_pylist())
    cfg = emb.EmbeddingConfig(epochs=st.embedding_epochs, max_poses=st.embedding_poses, seed=st.seed)
    key = _key("embedding", ids, asdict(cfg))
    rec = _record(folder)
    model = folder / "pose_embedding.onnx"
    if rec and rec.get("key") == key and model.is_file() and sha256_file(model) == rec.get("sha256"):
        return {**rec, "reused": True}
    try:
        import torch  # noqa: F401
    except ImportError:
        raise StageSkipped(
            "training the pose embedding needs torch (pip install 'animgan[train]'), or pass --embedding MODEL.onnx"
        ) from None
    clips = table_to_clips(table)
    train = [c.rotations for c in clips if c.split == "train" and c.kind == "real"]
    val = [c.rotations for c in clips if c.split == "val" and c.kind == "real"]
    if not train:
        raise StageSkipped("no train-split clips to train the pose embedding on")
    t0 = time.time()
    report = emb.train(
        emb.sample_poses(train, cfg.max_poses, cfg.seed),
        emb.sample_poses(val, max(1, cfg.max_poses // 10), cfg.seed + 1),
        folder,
        cfg,
        progress=progress,
    )
    rec = {
        "key": key,
        "ingest": mf.ingest_id(mf.load(out)),
        "model": str(model),
        "sha256": sha256_file(model),
        "trained": True,
        "report": asdict(report),
        "seconds": round(time.time() - t0, 2),
    }
    atomic_write_json(folder / STAGE_FILE, rec)
    return rec


def read_main_joints(out: Path, columns: list[str] | None = None):
    """OUT's per-clip main-joint table (the stage's, refused when stale; else a user's own
    main_joints.parquet), or None."""
    import pyarrow.feather as feather
    import pyarrow.parquet as pq

    out = mf.snapshot(Path(out))
    if (out / MAIN_JOINTS_FILE).is_file():
        mf.check_stage(out, (out / MAIN_JOINTS_FILE).parent)
        return feather.read_table(out / MAIN_JOINTS_FILE, columns=columns)
    if (out / USER_MAIN_JOINTS_FILE).is_file():
        if (out / USER_MAIN_JOINTS_FILE).with_name(STAGE_FILE).is_file():
            mf.check_stage(out, (out / USER_MAIN_JOINTS_FILE).parent)  # an older build's stage output
        return pq.read_table(out / USER_MAIN_JOINTS_FILE, columns=columns)
    return None


def clip_embeddings(embedder, rotations: list[np.ndarray]) -> list[np.ndarray]:
    """The embedding of each clip: the sequence of its pose codes (T, 20), one batched call."""
    if not rotations:
        return []
    lengths = [len(r) for r in rotations]
    codes = embedder(np.concatenate(rotations))
    return np.split(codes, np.cumsum(lengths)[:-1])


def run_stages(
    out: Path,
    st: StageSettings,
    progress: bool = True,
    only: list[str] | None = None,
    on_stage: Callable[[str, dict], None] | None = None,
) -> dict:
    """Run the stages in order; a stage that cannot run here is reported and skipped.  `out` is
    a staging generation (`animgan build` runs them in the one its ingest wrote), or a built
    OUT: then under OUT's lock, in a new generation published when they end.  With `progress`
    each stage says on stderr when it starts; `on_stage(name, result)` is called as each ends
    (the build's line for it, as it happens rather than all at the end)."""
    from animgan.pipeline import outdir, outlock

    out = Path(out)
    if outdir.is_build_folder(out):
        with outlock.hold(out), outdir.updating(out) as gen:
            return run_stages(gen, st, progress, only, on_stage)
    results: dict[str, dict] = {}
    for name, fn in STAGES:
        if only and name not in only:
            continue
        if progress:
            print(f"stage {name} ...", file=sys.stderr, flush=True)
        results[name] = _run_one(fn, out, st, progress)
        if on_stage is not None:
            on_stage(name, results[name])
    atomic_write_json(out / "stages.json", results)
    from animgan.pipeline.hub import write_readme

    write_readme(out)  # the Hugging Face configs now list the stage sets too
    return results


def _run_one(fn: Callable[[Path, StageSettings, bool], dict], out: Path, st: StageSettings, progress: bool) -> dict:
    """One stage's result: ok (in how long, whether its earlier output was taken as it is) or
    skipped, with why."""
    t0 = time.time()
    try:
        rec = fn(out, st, progress)
    except StageSkipped as e:
        return {"status": "skipped", "reason": str(e)}
    return {
        "status": "ok",
        "seconds": round(time.time() - t0, 2),
        **{k: v for k, v in rec.items() if k in ("report", "clips", "trained", "model", "reused")},
    }


def _rate_of(out: Path) -> dict:
    """What a stage's shard manifest records of the ingest set: its identity and its rate."""
    m = mf.load(out)
    fps, max_frames = mf.rate(m)
    return {"ingest": mf.ingest_id(m), "settings": {"fps": fps, "max_frames": max_frames}}


def _input_key(out: Path) -> list[str]:
    """What a later stage depends on: the ingest shards' hashes."""
    return [s["sha256"] for s in mf.load(out)["shards"]]


def augment_stage(out: Path, st: StageSettings, progress: bool = True) -> dict:
    """Cluster-driven augmentation: new train clips in OUT/augmented/, balance in balance.json."""
    from animgan.pipeline import augment as aug
    from animgan.pipeline.embedding import Embedder
    from animgan.pipeline.rows import clips_to_table, table_to_clips
    from animgan.pipeline.shardio import write_shard_set

    folder = Path(out) / "augmented"
    emb = (
        _record(Path(out) / EMBEDDING_DIR)
        if not st.embedding_model
        else {"sha256": sha256_file(Path(st.embedding_model)), "model": st.embedding_model}
    )
    if not emb or not Path(emb.get("model", "")).is_file():
        raise StageSkipped("no pose embedding (the embedding stage did not run)")
    opts = aug.AugmentOptions()
    key = _key("augment", _input_key(out), emb["sha256"], st.seed, asdict(opts))
    rec = _record(folder)
    if rec and rec.get("key") == key and (folder / mf.MANIFEST).is_file():
        return {**rec, "reused": True}
    clips = table_to_clips(mf.read_table(out))
    new, report = aug.augment(clips, Embedder(emb["model"]), st.seed, opts)
    m = write_shard_set(
        folder,
        [clips_to_table(new)] if new else [],
        {"stage": "augment", "key": key, **_rate_of(out)},
        fps=mf.rate(mf.load(out))[0],
    )
    atomic_write_json(folder / "balance.json", report)
    rec = {
        "key": key,
        "clips": m["totals"]["clips"],
        "report": {k: report[k] for k in report if "entropy" in k or "ratio" in k},
    }
    atomic_write_json(folder / STAGE_FILE, rec)
    return rec


def negatives_stage(out: Path, st: StageSettings, progress: bool = True) -> dict:
    """Synthetic hard negatives for the discriminator, in OUT/negatives/ (never in the training pool)."""
    from animgan.pipeline import negatives as neg
    from animgan.pipeline.rows import clips_to_table, table_to_clips
    from animgan.pipeline.shardio import write_shard_set

    folder = Path(out) / "negatives"
    opts = neg.NegativeOptions()
    key = _key("negatives", _input_key(out), st.seed, asdict(opts))
    rec = _record(folder)
    if rec and rec.get("key") == key and (folder / mf.MANIFEST).is_file():
        return {**rec, "reused": True}
    new = neg.negatives(table_to_clips(mf.read_table(out)), st.seed, options=opts)
    m = write_shard_set(
        folder,
        [clips_to_table(new)] if new else [],
        {"stage": "negatives", "key": key, **_rate_of(out)},
        fps=mf.rate(mf.load(out))[0],
    )
    ops: dict[str | None, int] = {}
    for c in new:
        ops[c.operator] = ops.get(c.operator, 0) + 1
    rec = {"key": key, "clips": m["totals"]["clips"], "report": {"operators": ops}}
    atomic_write_json(folder / STAGE_FILE, rec)
    return rec


def main_joints_stage(out: Path, st: StageSettings, progress: bool = True) -> dict:
    """ST-NBNN main joints of every real and augmented clip, in OUT/main_joints/main_joints.arrow
    (seq_id, predicted class, 21 joint weights, main joint indices and names)."""
    import pyarrow as pa
    import pyarrow.feather as feather

    from animgan.pipeline import main_joints as mj
    from animgan.pipeline.rows import table_to_clips

    out = Path(out)
    folder = out / "main_joints"
    aug = out / "augmented"
    aug_key = [s_["sha256"] for s_ in mf.load(aug)["shards"]] if (aug / mf.MANIFEST).is_file() else []
    cfg = mj.Config()
    key = _key("main_joints", _input_key(out), aug_key, asdict(cfg))
    rec = _record(folder)
    if rec and rec.get("key") == key and (out / MAIN_JOINTS_FILE).is_file():
        return {**rec, "reused": True}
    real = table_to_clips(mf.read_table(out))
    field = next((f for f in ("label", "style") if len(set(mj.training_set(real, f)[1])) >= 2), None)
    if field is None:
        raise StageSkipped("no label or style with two classes of two takes each to learn main joints from")
    train, y, dropped = mj.training_set(real, field)
    model = mj.fit(train, y, cfg, groups=[mj.take_key(c) for c in train])
    pool = real + (table_to_clips(mf.read_stage_table(out, aug)) if aug_key else [])
    pred, weights, sets = mj.predict(model, pool)
    folder.mkdir(parents=True, exist_ok=True)
    buf = pa.BufferOutputStream()
    feather.write_feather(mj.main_joints_table(pool, pred, weights, sets), buf, compression="zstd")
    atomic_write_bytes(out / MAIN_JOINTS_FILE, buf.getvalue().to_pybytes())
    with atomic_path(folder / "model.npz") as tmp:  # Model.save opens the path itself
        model.save(tmp)
    report = mj.evaluate(real, field, cfg, eval_splits=("val", "test"))
    rec = {
        "key": key,
        "ingest": mf.ingest_id(mf.load(out)),
        "clips": len(pool),
        "label_field": field,
        "report": {k: v for k, v in report.items() if k not in ("config",)},
    }
    atomic_write_json(folder / STAGE_FILE, json.loads(json.dumps(rec, default=str)))
    return rec


STAGES: list[tuple[str, Callable[[Path, StageSettings, bool], dict]]] = [
    ("embedding", embedding_stage),
    ("augment", augment_stage),
    ("negatives", negatives_stage),
    ("main_joints", main_joints_stage),
]
