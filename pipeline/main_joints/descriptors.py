"""ST-NBNN's snippet descriptors (docs/algorithms.md#st-nbnn-steps, steps 1-3) and the method's
settings (`Config`): hips-relative joint positions, L-frame snippets, the N temporal stages."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from animgan.core import skeleton as sk
from animgan.core.motion import Clip
from animgan.ops.kinematics import forward_kinematics

J = sk.N_JOINTS


@dataclass(frozen=True)
class Config:
    snippet_len: int = 10  # L (nbnn.cpp RANGE_ACTION_SNIPPET)
    n_stages: int = 15  # N (nbnn.cpp NUM_STAGES)
    penalty: float = 1.0  # liblinear -c and the QP's C (demo.m `penalty`)
    lam: float = 1.0  # the QP's L (demo.m `Lamdas`)
    pos_weight: float = 10.0  # weight of the positive class (demo.m `weight`)
    rounds: int = 1  # u/v alternations (stm_train.m T = 1)
    top_k: int = 5  # main joints per clip
    threshold: float | None = None  # if set: main joints = normalised weight >= threshold
    svm_tol: float = 1e-4
    svm_max_iter: int = 5000


def hips_relative_positions(clip: Clip) -> np.ndarray:
    """(T, 21, 3) joint positions from forward kinematics, minus the hips of the same frame
    (docs/algorithms.md#st-nbnn-steps, step 1).  The clip is already facing +Z at frame 0."""
    p = forward_kinematics(clip.rotations, clip.root_position)
    return p - p[:, :1]


def pad_frames(p: np.ndarray, length: int) -> np.ndarray:
    """Hold the last frame until there are at least `length` frames (nbnn.cpp's virNumFrame padding;
    the demo never needed it, our 5 fps clips can be 2 frames long)."""
    if len(p) >= length:
        return p
    return np.concatenate([p, np.repeat(p[-1:], length - len(p), axis=0)])


def _normalise_rows(a: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return np.divide(a, n, out=np.zeros_like(a), where=n > 0)  # nbnn.cpp: leave an all-zero part as is


def snippets(p: np.ndarray, snippet_len: int, starts: np.ndarray | None = None) -> np.ndarray:
    """Snippet descriptors (n, 2 * L * J * 3) of hips-relative positions `p` (F, J, 3): the L
    frames' positions, L2-normalised, then their first differences, L2-normalised.  `starts` = first
    frames (default: every stride-1 start)."""
    p = pad_frames(np.asarray(p, dtype=np.float64), snippet_len)
    flat = p.reshape(len(p), -1)
    vel = np.zeros_like(flat)
    vel[:-1] = flat[1:] - flat[:-1]  # nbnn.cpp: 0 for the last frame of the clip
    win_p = np.lib.stride_tricks.sliding_window_view(flat, snippet_len, axis=0)  # (F-L+1, J*3, L)
    win_v = np.lib.stride_tricks.sliding_window_view(vel, snippet_len, axis=0)
    if starts is not None:
        win_p, win_v = win_p[starts], win_v[starts]
    # frame-major, then joint, then xyz: the demo's layout
    a = win_p.transpose(0, 2, 1).reshape(len(win_p), -1)
    b = win_v.transpose(0, 2, 1).reshape(len(win_v), -1)
    return np.concatenate([_normalise_rows(a), _normalise_rows(b)], axis=1).astype(np.float32)


def stage_starts(n_frames: int, snippet_len: int, n_stages: int) -> np.ndarray:
    """First frames of the N temporal stages: floor(k (F - L) / (N - 1)) (docs/algorithms.md#st-nbnn-steps, step 3)."""
    span = max(n_frames, snippet_len) - snippet_len
    k = np.arange(n_stages)
    return np.floor(k * span / max(n_stages - 1, 1)).astype(np.int64)


def stage_snippets(positions: Sequence[np.ndarray], cfg: Config) -> np.ndarray:
    """(n_clips, N, D) stage descriptors."""
    return np.stack(
        [snippets(p, cfg.snippet_len, stage_starts(len(p), cfg.snippet_len, cfg.n_stages)) for p in positions]
    )


def joint_of_dim(snippet_len: int) -> np.ndarray:
    """Joint index of every descriptor dimension (D,)."""
    one_part = np.tile(np.repeat(np.arange(J), 3), snippet_len)
    return np.concatenate([one_part, one_part])
