"""Pose embedding: an L1-sparse autoencoder on single poses (21 x 4 quaternions -> 20-d code).

Trained with torch on poses sampled from the train split, exported to ONNX, and used through
onnxruntime everywhere else (ingest and augmentation need no torch at run time).

Input convention: each joint's quaternion is put in the w >= 0 hemisphere first, since q and -q
are the same rotation and clips are only sign-continuous within themselves.  The decoder's output
is normalised per joint.  The code is the encoder's output after a ReLU, so sparsity is literal:
entries are exactly zero, and the L1 penalty drives most of them there.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from animgan.core import onnx
from animgan.core import skeleton as sk
from animgan.core.files import atomic_path, atomic_write_json, sha256_file

CODE_DIM = 20
POSE_DIM = sk.N_JOINTS * 4
INPUT_NAME, CODE_NAME, RECON_NAME = "pose", "code", "reconstruction"


@dataclass
class EmbeddingConfig:
    code_dim: int = CODE_DIM
    # hidden=256, dropout=0.1, steps=7000 bring a clip's own encoding from 5.0 to 2.5 cm of it on
    # Bandai-Namco set 2, yet STC-GAN trained on that embedding scored worse: the defaults stay
    # until the generator makes use of a richer code (docs/research-log.md#embedding-floor)
    hidden: int = 128
    l1: float = 1e-3  # weight of the L1 sparsity penalty on the code
    dropout: float = 0.5  # the paper's value
    lr: float = 1e-3  # the paper's 1e-4 is slow with Adam on CPU-sized budgets
    epochs: int | None = None  # None: at least MIN_EPOCHS, and enough for `steps` optimiser steps
    steps: int = 0  # optimiser steps at least (0: MIN_EPOCHS epochs)
    batch_size: int = 512
    max_poses: int = 1_000_000  # the paper trains on up to 1M randomly selected poses
    seed: int = 0


@dataclass
class EmbeddingReport:
    train_poses: int
    val_poses: int
    val_angle_error_deg: float  # mean per-joint rotation angle error of the reconstruction
    val_angle_error_p90_deg: float
    code_zero_fraction: float  # share of code entries that are exactly zero (val)
    code_active_per_pose: float  # mean non-zero entries per pose (val)
    seconds: float
    config: dict = field(default_factory=dict)


def canonical_hemisphere(rotations: np.ndarray) -> np.ndarray:
    """(N, 21, 4) -> (N, 84) float32 with every quaternion's w >= 0."""
    q = np.asarray(rotations, dtype=np.float32).reshape(-1, sk.N_JOINTS, 4)
    q = np.where(q[..., :1] < 0, -q, q)
    return q.reshape(len(q), POSE_DIM)


def angle_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per joint rotation angle between two (N, 84) pose arrays, degrees (N, 21)."""
    qa = a.reshape(-1, sk.N_JOINTS, 4)
    qb = b.reshape(-1, sk.N_JOINTS, 4)
    qa = qa / np.linalg.norm(qa, axis=-1, keepdims=True)
    qb = qb / np.linalg.norm(qb, axis=-1, keepdims=True)
    d = np.abs(np.sum(qa * qb, axis=-1)).clip(0, 1)
    return np.degrees(2 * np.arccos(d))


def sample_poses(clip_rotations: list[np.ndarray], max_poses: int, seed: int) -> np.ndarray:
    """Uniformly sample up to max_poses poses from a list of (T, 21, 4) clips."""
    allp = (
        np.concatenate([r.reshape(-1, sk.N_JOINTS, 4) for r in clip_rotations])
        if clip_rotations
        else np.zeros((0, 21, 4))
    )
    if len(allp) > max_poses:
        idx = np.random.default_rng(seed).choice(len(allp), max_poses, replace=False)
        allp = allp[np.sort(idx)]
    return canonical_hemisphere(allp)


def _torch_model(cfg: EmbeddingConfig):
    import torch
    from torch import nn

    class SparseAE(nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = nn.Sequential(
                nn.Linear(POSE_DIM, cfg.hidden),
                nn.LeakyReLU(0.2),
                nn.Dropout(cfg.dropout),
                nn.Linear(cfg.hidden, cfg.code_dim),
                nn.ReLU(),
            )
            self.decoder = nn.Sequential(
                nn.Linear(cfg.code_dim, cfg.hidden), nn.LeakyReLU(0.2), nn.Linear(cfg.hidden, POSE_DIM)
            )

        def forward(self, x):
            code = self.encoder(x)
            out = self.decoder(code).view(-1, sk.N_JOINTS, 4)
            out = out / out.norm(dim=-1, keepdim=True).clamp_min(1e-8)
            return code, out.view(-1, POSE_DIM)

    torch.manual_seed(cfg.seed)
    return SparseAE()


MIN_EPOCHS = 30


def n_epochs(cfg: EmbeddingConfig, n_poses: int) -> int:
    """The epochs to train: cfg.epochs when given, else MIN_EPOCHS or as many as `cfg.steps`
    optimiser steps take (a small corpus of 12k poses has 24 steps an epoch: 30 epochs left the
    embedding far from converged)."""
    if cfg.epochs is not None:
        return cfg.epochs
    per_epoch = max(1, -(-n_poses // cfg.batch_size))
    return max(MIN_EPOCHS, -(-cfg.steps // per_epoch))


def train(
    train_poses: np.ndarray,
    val_poses: np.ndarray,
    out_dir: Path,
    cfg: EmbeddingConfig | None = None,
    progress: bool = False,
) -> EmbeddingReport:
    """Train the sparse autoencoder, export `out_dir/pose_embedding.onnx` and its report."""
    import torch

    cfg = cfg or EmbeddingConfig()
    t0 = time.time()
    torch.manual_seed(cfg.seed)
    # One thread: the model is small, and two threads on a busy 2-core machine were 10x slower.
    torch.set_num_threads(1)
    model = _torch_model(cfg)
    x = torch.from_numpy(np.ascontiguousarray(train_poses, dtype=np.float32))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    epochs = range(n_epochs(cfg, len(x)))
    if progress:
        from tqdm import tqdm

        epochs = tqdm(epochs, desc="pose embedding", unit="epoch")
    for _ in epochs:
        model.train()
        perm = torch.randperm(len(x), generator=gen)
        for i in range(0, len(x), cfg.batch_size):
            xb = x[perm[i : i + cfg.batch_size]]
            code, rec = model(xb)
            # sign-invariant reconstruction: 1 - |<q, q_hat>| per joint, plus the L1 penalty
            dots = (rec.view(-1, sk.N_JOINTS, 4) * xb.view(-1, sk.N_JOINTS, 4)).sum(-1).abs()
            loss = (1 - dots).mean() + cfg.l1 * code.abs().sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    model.eval()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "pose_embedding.onnx"
    dummy = torch.zeros(2, POSE_DIM)
    with atomic_path(path) as tmp:  # the exporter takes a file name
        torch.onnx.export(
            model,
            (dummy,),
            str(tmp),
            input_names=[INPUT_NAME],
            output_names=[CODE_NAME, RECON_NAME],
            dynamic_axes={INPUT_NAME: {0: "n"}, CODE_NAME: {0: "n"}, RECON_NAME: {0: "n"}},
            opset_version=17,
            dynamo=False,
        )
    emb = Embedder(path)
    code, rec = emb.run(val_poses)
    err = angle_error_deg(rec, val_poses) if len(val_poses) else np.zeros((0, 21))
    report = EmbeddingReport(
        train_poses=int(len(train_poses)),
        val_poses=int(len(val_poses)),
        val_angle_error_deg=float(err.mean()) if err.size else float("nan"),
        val_angle_error_p90_deg=float(np.percentile(err, 90)) if err.size else float("nan"),
        code_zero_fraction=float((code == 0).mean()) if code.size else float("nan"),
        code_active_per_pose=float((code != 0).sum(1).mean()) if code.size else float("nan"),
        seconds=round(time.time() - t0, 2),
        config={**asdict(cfg), "epochs": n_epochs(cfg, len(train_poses))},  # the epochs it ran
    )
    atomic_write_json(out_dir / "pose_embedding.json", {**asdict(report), "sha256": sha256_file(path)})
    return report


class Embedder:
    """The exported embedding under onnxruntime; one inference session per process and model."""

    def __init__(self, path: str | Path, threads: int = 1):
        self.path = str(Path(path).resolve())
        self.session = onnx.session(path, threads, what="pose-embedding")
        names = [o.name for o in self.session.get_outputs()]
        if names[:2] != [CODE_NAME, RECON_NAME]:
            raise ValueError(f"{path}: not an animgan pose embedding (outputs {names})")

    def run(self, poses: np.ndarray, batch: int = 65536) -> tuple[np.ndarray, np.ndarray]:
        x = canonical_hemisphere(poses) if poses.ndim == 3 or poses.shape[-1] == 4 else np.asarray(poses, np.float32)
        codes, recs = [], []
        for i in range(0, len(x), batch):
            c, r = self.session.run([CODE_NAME, RECON_NAME], {INPUT_NAME: x[i : i + batch]})
            codes.append(c)
            recs.append(r)
        if not codes:
            return np.zeros((0, CODE_DIM), np.float32), np.zeros((0, POSE_DIM), np.float32)
        return np.concatenate(codes), np.concatenate(recs)

    def __call__(self, rotations: np.ndarray) -> np.ndarray:
        """(N, 21, 4) poses -> (N, 20) codes."""
        return self.run(np.asarray(rotations).reshape(-1, sk.N_JOINTS, 4))[0]

    def embed_clip(self, rotations: np.ndarray) -> np.ndarray:
        """A clip's embedding: the sequence of its pose codes (T, 20)."""
        return self(rotations)
