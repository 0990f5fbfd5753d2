"""Training data straight over the Arrow shards: no conversion step.

The shards are read through `schemas.manifest.read_table` (hashes and row counts checked), the
frame columns are flattened once into contiguous numpy buffers (zero-copy from Arrow where the
layout allows), and each clip's pose codes are computed once for all frames with the exported
embedding under onnxruntime.  A `WindowDataset` then serves fixed-length windows of T frames:
random windows for training (reseeded per epoch and clip index, so runs and resumes are
deterministic without any sampler state), the first T frames otherwise; shorter clips are padded
by holding their last frame and a mask marks the real frames.

Rows come from the ingest shards and, when built, the stage outputs OUT/augmented/ and
OUT/negatives/.  Only kind in {real, augmented} of the train split are trained on
(`pipeline.negatives.training_pool`); hard negatives (kind == "negative") are served separately for
D's fake side and never as real motion.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from torch.utils.data import Dataset

from animgan.core import skeleton as sk
from animgan.model.config import LABEL_FIELDS
from animgan.pipeline.rows import frames_flat
from animgan.schemas import manifest as mf

log = logging.getLogger(__name__)

TRAINING_KINDS = ("real", "augmented")
NO_LABEL = "<none>"  # how a missing label is shown (checkpoints from before 2026-12-24 had it as a class)
IGNORE_INDEX = -100  # a clip's label index when it has none: torch's cross-entropy ignore_index, never a class
MAIN_JOINTS_FILE = Path("main_joints")  # the main-joint table's folder (pipeline.stages.read_main_joints)
NEGATIVES_DIR = "negatives"
AUGMENTED_DIR = "augmented"
EMBEDDING_FILE = Path("embedding") / "pose_embedding.onnx"
COLUMNS = ["seq_id", "label", "style", "split", "kind", "derived_from", "n_frames", "rotations", "root_position"]


def _select(table: pa.Table, kinds: tuple[str, ...], split: str | None) -> pa.Table:
    mask = pc.is_in(table.column("kind"), value_set=pa.array(kinds))
    if split is not None:
        mask = pc.and_(mask, pc.equal(table.column("split"), split))
    return table.filter(mask)


def training_rows(table: pa.Table, split: str | None = "train") -> pa.Table:
    """Rows a generator or D's real side may learn from (the shared helper when it exists)."""
    try:
        from animgan.pipeline.negatives import training_pool
    except ImportError:
        return _select(table, TRAINING_KINDS, split)
    return training_pool(table, split)


def read_all(out: Path, columns: list[str] | None = COLUMNS) -> pa.Table:
    """The ingest shards plus the stage outputs OUT/augmented/ and OUT/negatives/ when built
    (each through its manifest, hashes checked, a stage set refused when it was not made from
    these ingest shards); a seq_id seen twice is kept once."""
    out = mf.snapshot(out)  # one generation for every shard set
    parts = [mf.read_table(out, columns=columns)]
    for sub in (AUGMENTED_DIR, NEGATIVES_DIR):
        if (Path(out) / sub / mf.MANIFEST).is_file():
            parts.append(mf.read_stage_table(out, Path(out) / sub, columns=columns).cast(parts[0].schema))
    merged = pa.concat_tables(parts)
    ids = np.asarray(merged.column("seq_id").to_pylist(), dtype=object)
    _, first = np.unique(ids, return_index=True)
    return merged if len(first) == len(ids) else merged.take(pa.array(np.sort(first)))


def negative_rows(table: pa.Table, split: str | None = "train") -> pa.Table:
    """Hard negatives (kind == "negative") of `split`, for D's fake side."""
    try:
        from animgan.pipeline.negatives import negative_pool
    except ImportError:
        return _select(table, ("negative",), split)
    return negative_pool(table, split)


def load_main_joint_weights(out: Path, uniform_mix: float = 0.0) -> dict[str, np.ndarray] | None:
    """seq_id -> 21 joint weights (mean 1) from OUT's main-joint table (pipeline.stages.
    read_main_joints: the stage's main_joints.arrow, or a user's own main_joints.parquet), or None.

    Accepts a `weights` or `joint_weights` column of 21 numbers, or only a `main_joints` list
    (indices or joint names: weight 1 on those joints, 0 elsewhere).  `uniform_mix` blends in
    equal weights (w = (1 - a) w_main + a), so joints outside the main set keep some conditioning:
    ST-NBNN's weights are sharp (two hands ~0.45 each for the hand-waving classes)."""
    from animgan.pipeline.stages import read_main_joints

    t = read_main_joints(out)
    if t is None:
        return None
    path = Path(out) / MAIN_JOINTS_FILE
    ids = t.column("seq_id").to_pylist()
    col = next((c for c in ("weights", "joint_weights") if c in t.column_names), None)
    if col is not None:
        w = np.asarray(t.column(col).to_pylist(), dtype=np.float64).reshape(len(ids), sk.N_JOINTS)
    elif "main_joints" in t.column_names:
        w = np.zeros((len(ids), sk.N_JOINTS))
        for r, js in enumerate(t.column("main_joints").to_pylist()):
            w[r, [sk.INDEX[j] if isinstance(j, str) else int(j) for j in js or []]] = 1.0
    else:
        raise ValueError(f"{path}: no weights, joint_weights or main_joints column")
    w = np.clip(np.nan_to_num(w), 0.0, None)
    s = w.sum(1, keepdims=True)
    w = np.where(s > 0, w / np.where(s > 0, s, 1.0) * sk.N_JOINTS, 1.0)
    w = (1.0 - uniform_mix) * w + uniform_mix
    return {i: row.astype(np.float32) for i, row in zip(ids, w)}


@dataclass
class ClipArrays:
    """A set of clips as contiguous buffers; clip i is frames starts[i]:starts[i+1]."""

    seq_ids: list[str]
    rotations: np.ndarray  # (F, 21, 4) float32
    root: np.ndarray  # (F, 3) float32
    codes: np.ndarray  # (F, 20) float32 (zeros when no embedding is used)
    starts: np.ndarray  # (n + 1,) int64
    labels: np.ndarray  # (n,) int64 index into the vocabulary
    weights: np.ndarray  # (n, 21) float32 main-joint weights, mean 1
    splits: list[str]

    def __len__(self) -> int:
        return len(self.seq_ids)

    def clip(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, b = self.starts[i], self.starts[i + 1]
        return self.rotations[a:b], self.root[a:b], self.codes[a:b]


def _check_field(field: str) -> str:
    if field not in LABEL_FIELDS:
        raise ValueError(f"label field must be one of {', '.join(LABEL_FIELDS)}, not {field!r}")
    return field


def label_vocabulary(table: pa.Table, field: str = "label") -> list[str]:
    """Sorted values of the label column `field` ("label": content/action, "style": style); a
    clip without one adds no class (its index is IGNORE_INDEX)."""
    return sorted(set(table.column(_check_field(field)).to_pylist()) - {None})


def clip_arrays(
    table: pa.Table,
    embedder=None,
    vocab: list[str] | None = None,
    weights: dict[str, np.ndarray] | None = None,
    label_field: str = "label",
) -> ClipArrays:
    rot, starts = frames_flat(table.column("rotations"), sk.N_JOINTS * 4)
    root, _ = frames_flat(table.column("root_position"), 3)
    rot = rot.reshape(-1, sk.N_JOINTS, 4)
    codes = (
        embedder(rot).astype(np.float32) if embedder is not None and len(rot) else np.zeros((len(rot), 20), np.float32)
    )
    ids = table.column("seq_id").to_pylist()
    vocab = vocab or label_vocabulary(table, label_field)
    index: dict[str | None, int] = {v: i for i, v in enumerate(vocab)}
    if NO_LABEL in index:
        raise ValueError(f"{NO_LABEL!r} is not a label: a clip without one gets index {IGNORE_INDEX}")
    index[None] = IGNORE_INDEX
    names = table.column(_check_field(label_field)).to_pylist()
    missing = sorted(set(names) - set(index))
    if missing:  # never another label's class
        raise ValueError(
            f"{sum(n in missing for n in names)} clip(s) carry {label_field}(s) the vocabulary "
            f"({len(vocab)} entries) does not have: {', '.join(missing[:10])}"
        )
    labels = np.array([index[n] for n in names], dtype=np.int64)
    parents = table.column("derived_from").to_pylist()
    uniform = np.ones(sk.N_JOINTS, np.float32)
    w = (
        np.stack(
            [
                (
                    weights[i]
                    if weights and i in weights
                    else weights[p[0]]
                    if weights and p and p[0] in weights
                    else uniform
                )
                for i, p in zip(ids, parents)
            ]
        )
        if ids
        else np.zeros((0, sk.N_JOINTS), np.float32)
    )
    return ClipArrays(ids, rot, root, codes, starts, labels, w.astype(np.float32), table.column("split").to_pylist())


class WindowDataset(Dataset):
    """Fixed-length windows of T frames over `ClipArrays` (see module docstring)."""

    def __init__(self, clips: ClipArrays, frames: int, seed: int = 0, random_windows: bool = True):
        self.clips, self.frames, self.seed, self.random = clips, int(frames), int(seed), random_windows
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.clips)

    def window(self, i: int) -> tuple[int, int]:
        n = int(self.clips.starts[i + 1] - self.clips.starts[i])
        if not self.random or n <= self.frames:
            return 0, min(n, self.frames)
        start = int(np.random.default_rng((self.seed, self.epoch, i)).integers(0, n - self.frames + 1))
        return start, self.frames

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        start, length = self.window(i)
        a = int(self.clips.starts[i]) + start
        idx = a + np.minimum(np.arange(self.frames), length - 1)  # hold the last frame
        return {
            "rotations": self.clips.rotations[idx],
            "root": self.clips.root[idx],
            "codes": self.clips.codes[idx],
            "mask": (np.arange(self.frames) < length).astype(np.float32),
            "label": self.clips.labels[i],
            "weights": self.clips.weights[i],
            "index": np.int64(i),
        }


@dataclass
class TrainingData:
    train: ClipArrays
    val: ClipArrays
    negatives: ClipArrays
    vocab: list[str]
    embedding: str | None
    main_joints: bool
    pose_spread: float = 1.0  # m^2, see `pose_spread`
    label_spread: float = 0.0  # m, see `label_spread`
    fps: float = 5.0  # the data set's rate (its manifest's settings)


def pose_spread(clips: ClipArrays) -> float:
    """Mean squared distance (m^2) of the hips-relative joint positions from the mean pose over
    every frame of `clips`: the data's own scale, which makes the spatiotemporal loss unit-free
    (a generator that ignores its reference scores about 1, a perfect copy 0)."""
    from animgan.ops.kinematics import forward_kinematics

    if len(clips.rotations) == 0:
        return 1.0
    pos = forward_kinematics(clips.rotations.astype(np.float64), np.zeros((len(clips.rotations), 3)))
    spread = float(((pos - pos.mean(axis=0)) ** 2).sum(-1).mean())
    return spread if spread > 1e-8 else 1.0


def label_spread(clips: ClipArrays, pairs: int = 2000, seed: int = 0) -> float:
    """How far apart two real clips with the same label are: the mean absolute difference (m)
    of hips-relative joint positions between a random frame of one clip and a random frame of
    another with the same label, over `pairs` draws (the target of the C-GAN's diversity term:
    model/steps.py).  0 when no label has two clips."""
    from animgan.ops.kinematics import forward_kinematics

    rng = np.random.default_rng(seed)
    by_label = [np.flatnonzero(clips.labels == lab) for lab in np.unique(clips.labels) if lab >= 0]
    by_label = [ix for ix in by_label if len(ix) >= 2]
    if not by_label:
        return 0.0
    sizes = np.array([len(ix) for ix in by_label], dtype=np.float64)
    which = rng.choice(len(by_label), size=pairs, p=sizes / sizes.sum())
    a = np.empty(pairs, dtype=np.int64)
    b = np.empty(pairs, dtype=np.int64)
    for k, ix in enumerate(by_label):  # one draw per label, not per pair
        sel = which == k
        i = rng.integers(len(ix), size=sel.sum())
        j = (i + rng.integers(1, len(ix), size=sel.sum())) % len(ix)  # a different clip
        a[sel], b[sel] = ix[i], ix[j]
    lengths = np.diff(clips.starts)

    def frames(c: np.ndarray) -> np.ndarray:
        return clips.starts[c] + (rng.random(len(c)) * lengths[c]).astype(np.int64)

    rot = clips.rotations.astype(np.float64)
    zero = np.zeros((pairs, 3))
    pa = forward_kinematics(rot[frames(a)], zero)
    pb = forward_kinematics(rot[frames(b)], zero)
    return float(np.abs(pa - pb).mean())


def labelled(out: Path, table: pa.Table, field: str) -> pa.Table:
    """The rows with a `field` value (the C-GAN's training set); how many were left out is logged,
    and a build with none is refused."""
    import pyarrow.compute as pc

    kept = table.filter(pc.is_valid(table.column(_check_field(field))))
    if kept.num_rows < table.num_rows:
        log.info(
            "%d clip(s) of %s have no %s: the C-GAN does not train on them", table.num_rows - kept.num_rows, out, field
        )
    if kept.num_rows == 0:
        raise ValueError(f"{out}: no clip has a {field!r} value to condition the C-GAN on")
    return kept


class EmptyBuild(mf.ManifestError):
    """A build with no clips at all (every input refused): one line naming the refusals' report,
    instead of the missing pose embedding the empty build could not train."""


def check_not_empty(out: Path, table: pa.Table) -> None:
    """EmptyBuild when `table` (the build `out` read) holds no clip."""
    if table.num_rows:
        return
    totals = mf.load(out).get("totals", {})
    refused = f"{totals.get('failed', 0)} of {totals.get('inputs', 0)} input(s) refused"
    raise EmptyBuild(
        f"{out}: the build has 0 clips ({refused}; the reasons are in {out / mf.REPORT}): nothing to train on"
    )


def find_embedding(out: Path, embedding: str | Path | None = None) -> Path:
    path = Path(embedding) if embedding else Path(out) / EMBEDDING_FILE
    if not embedding and path.is_file():
        mf.check_stage(out, path.parent)  # an embedding trained on other clips is refused
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: no pose embedding; run `animgan build` (embedding stage) on {out} or pass an embedding model"
        )
    return path


def load_training_data(
    out: str | Path,
    model: str = "stc",
    embedding: str | Path | None = None,
    uniform_mix: float = 0.25,
    label_field: str = "label",
) -> TrainingData:
    """Everything the trainer needs from a built data set folder OUT; the C-GAN's labels come
    from the column `label_field`."""
    from animgan.pipeline.embedding import Embedder

    out = mf.snapshot(Path(out))  # one generation: shards, embedding and main joints agree
    table = read_all(out)
    check_not_empty(out, table)  # before the embedding: an empty build trains none
    emb_path = find_embedding(out, embedding) if model == "stc" else None
    embedder = Embedder(emb_path) if emb_path else None
    weights = load_main_joint_weights(out, uniform_mix)
    if weights is None:
        log.warning("no %s in %s: the spatiotemporal loss weights all joints equally", MAIN_JOINTS_FILE, out)
    if model == "cgan":  # a label-conditioned model has no condition for a clip without a label
        table = labelled(out, table, label_field)
    train_t = training_rows(table, "train")
    if train_t.num_rows == 0:
        raise ValueError(f"{out}: no real/augmented clips in the train split")
    # every label of the data set has its class (one only in val is still that label, never class 0)
    vocab = label_vocabulary(table, label_field)
    train = clip_arrays(train_t, embedder, vocab, weights, label_field)
    return TrainingData(
        train=train,
        val=clip_arrays(training_rows(table, "val"), embedder, vocab, weights, label_field),
        negatives=clip_arrays(negative_rows(table, "train"), embedder, vocab, weights, label_field),
        vocab=vocab,
        embedding=str(emb_path) if emb_path else None,
        main_joints=weights is not None,
        pose_spread=pose_spread(train),
        label_spread=label_spread(train),
        fps=mf.rate(mf.load(out))[0],
    )
