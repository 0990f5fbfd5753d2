"""A training run's folder and its checkpoint format: the file names generation and evaluation
read (`last.pt`, metrics, the copied pose embedding) and checkpoints that are plain data
(tensors, numbers, strings, lists, dicts), written atomically and loaded with
`torch.load(weights_only=True)`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from animgan.core.files import atomic_open

if TYPE_CHECKING:
    from animgan.model.config import TrainConfig
    from animgan.pipeline.embedding import Embedder

CHECKPOINT_FORMAT = 1


LAST = "last.pt"


METRICS = "metrics.csv"


VAL_METRICS = "val.csv"


CURVES = "loss_curves.png"


EMBEDDING_COPY = "pose_embedding.onnx"


def plain(obj):
    """Config values as plain JSON-able types (tuples -> lists)."""
    return json.loads(json.dumps(obj))


def save_checkpoint(path: Path, state: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path) as f:
        torch.save(state, f)


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used (missing, damaged, not animgan's)."""


def load_checkpoint(path: str | Path) -> dict:
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except Exception as e:  # torch raises many kinds on a damaged file (RuntimeError, UnpicklingError, EOFError)
        raise CheckpointError(
            f"{path}: damaged or not a checkpoint ({type(e).__name__}: "
            f"{str(e).strip().splitlines()[0][:200] if str(e).strip() else 'unreadable'})"
        ) from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not an animgan STC-GAN checkpoint (format {CHECKPOINT_FORMAT})")
    return ck


def run_embedding(run: Path, recorded: str | None) -> str | None:
    """The pose embedding a run's G reads: the copy in the run folder (EMBEDDING_COPY), else the
    model its config names (`recorded`).  Not the data set's path first: a build publishes new
    generations and removes old ones, so that path may be gone."""
    copy = Path(run) / EMBEDDING_COPY
    return str(copy) if copy.is_file() else recorded


def run_embedder(run_dir: str | Path, cfg: TrainConfig) -> Embedder | None:
    """The pose embedder an STC-GAN run's references are coded with: the run folder's copy
    (EMBEDDING_COPY), else the model its config names; None for a C-GAN run (no reference)."""
    if cfg.model != "stc":
        return None
    from animgan.model.data import find_embedding
    from animgan.pipeline.embedding import Embedder

    run = Path(run_dir)
    return Embedder(find_embedding(run, Path(run_embedding(run, cfg.embedding) or "")))
