"""Action recogniser for evaluation (Action2Motion / ACTOR protocol, docs/algorithms.md#generation-metrics).

A small GRU classifier over hip-relative joint positions (T, 21, 3) of the canonical skeleton,
trained on the real train split's labels.  Its penultimate activations (`features`, FEATURE_DIM)
are the feature space of FID, Diversity and Multimodality; its top-1 prediction gives the
recogniser agreement of a generated clip with its reference's label.

Input is hip-relative on purpose: the C-GAN has no root trajectory (its hips stay over the
origin) while STC-GAN copies the reference's, so a recogniser that saw root motion would judge
the root copy, not the generated pose sequence.  Positions stay in world axes (clips are
normalised to face +Z at frame 0), so turning left / right stays visible.

Saved as a plain dict (`state_dict` of tensors + `meta` of str / int / float / lists) so it loads
with `torch.load(weights_only=True)`; `meta["dataset_version"]` is the SHA-256 of the manifest's
shard hashes, so features from a recogniser trained on another data set version are refused.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence

from animgan.core import skeleton as sk
from animgan.ops import kinematics

FEATURE_DIM = 32
FORMAT = "animgan-recogniser-1"


def dataset_version(manifest: dict) -> str:
    """SHA-256 over the manifest's shard SHA-256 list (order as listed)."""
    return hashlib.sha256("\n".join(s["sha256"] for s in manifest["shards"]).encode()).hexdigest()


def hip_relative(rotations: np.ndarray, root_position: np.ndarray) -> np.ndarray:
    """(T, 21, 4), (T, 3) -> (T, 63) float32 joint positions minus the hips position."""
    pos = kinematics.forward_kinematics(rotations, root_position)
    return (pos - pos[:, :1]).reshape(len(pos), -1).astype(np.float32)


class Recogniser(nn.Module):
    def __init__(self, n_labels: int, hidden: int = 64, feature_dim: int = FEATURE_DIM):
        super().__init__()
        self.gru = nn.GRU(sk.N_JOINTS * 3, hidden, num_layers=2, batch_first=True)
        self.feat = nn.Sequential(nn.Linear(hidden, feature_dim), nn.ReLU())
        self.head = nn.Linear(feature_dim, n_labels)

    def features(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """Padded (B, T, 63) + lengths -> (B, feature_dim) penultimate activations."""
        packed = pack_padded_sequence(x, lengths.cpu(), batch_first=True, enforce_sorted=False)
        _, h = self.gru(packed)
        return self.feat(h[-1])

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x, lengths))


def _pad(seqs: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    lengths = np.array([len(s) for s in seqs], dtype=np.int64)
    x = np.zeros((len(seqs), lengths.max(), seqs[0].shape[1]), np.float32)
    for i, s in enumerate(seqs):
        x[i, : len(s)] = s
    return torch.from_numpy(x), torch.from_numpy(lengths)


def train_recogniser(
    seqs: list[np.ndarray],
    labels: np.ndarray,
    vocab: list[str],
    val: tuple[list[np.ndarray], np.ndarray] | None = None,
    epochs: int = 60,
    batch: int = 32,
    lr: float = 2e-3,
    seed: int = 0,
    dataset: str = "",
) -> tuple[Recogniser, dict]:
    """Train on hip-relative sequences; keeps the epoch with the best val accuracy (last if no val).
    Returns the model (eval mode) and plain metadata."""
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = Recogniser(len(vocab))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    y_all = torch.as_tensor(np.asarray(labels), dtype=torch.long)
    best, best_acc, history = None, -1.0, []
    for epoch in range(epochs):
        model.train()
        order = rng.permutation(len(seqs))
        for a in range(0, len(order), batch):
            idx = order[a : a + batch]
            x, n = _pad([seqs[i] for i in idx])
            loss = nn.functional.cross_entropy(model(x, n), y_all[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        acc = accuracy(model, *val) if val is not None and len(val[0]) else float(epoch)
        history.append(acc)
        if acc >= best_acc:
            best_acc, best = acc, {k: v.detach().clone() for k, v in model.state_dict().items()}
    if best is None:  # no epoch ran (every epoch's accuracy is >= 0 > the initial best_acc)
        raise ValueError(f"epochs must be at least 1, not {epochs}")
    model.load_state_dict(best)
    model.eval()
    meta = {
        "format": FORMAT,
        "vocab": list(vocab),
        "feature_dim": FEATURE_DIM,
        "epochs": epochs,
        "seed": seed,
        "dataset_version": dataset,
        "train_clips": len(seqs),
        "val_accuracy": float(best_acc) if val is not None else None,
    }
    return model, meta


@torch.no_grad()
def predict(model: Recogniser, seqs: list[np.ndarray], batch: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """-> (features (N, feature_dim) float64, predicted label index (N,))."""
    model.eval()
    feats, preds = [], []
    for a in range(0, len(seqs), batch):
        x, n = _pad(seqs[a : a + batch])
        f = model.features(x, n)
        feats.append(f.numpy().astype(np.float64))
        preds.append(model.head(f).argmax(1).numpy())
    return np.concatenate(feats), np.concatenate(preds)


def accuracy(model: Recogniser, seqs: list[np.ndarray], labels: np.ndarray) -> float:
    return float(np.mean(predict(model, seqs)[1] == np.asarray(labels)))


def save(path: str | Path, model: Recogniser, meta: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": model.state_dict(), "meta": meta}, path)
    return path


def load(path: str | Path, dataset: str | None = None) -> tuple[Recogniser, dict]:
    """Load with weights_only=True; refuse a recogniser trained on another data set version."""
    ck = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ck, dict) or ck.get("meta", {}).get("format") != FORMAT:
        raise ValueError(f"{path}: not an animgan recogniser ({FORMAT})")
    meta = ck["meta"]
    if dataset is not None and meta.get("dataset_version") != dataset:
        raise ValueError(f"{path}: trained on data set {meta.get('dataset_version', '?')[:12]}, not {dataset[:12]}")
    model = Recogniser(len(meta["vocab"]), feature_dim=int(meta["feature_dim"]))
    model.load_state_dict(ck["state_dict"])
    model.eval()
    return model, meta
