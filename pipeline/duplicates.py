"""Near-identical canonical clips from different inputs: one take arriving twice (CMU as BVH and
inside another collection, one motion exported in two formats, a re-export with other channels).

Byte-identical inputs are caught by their hashes in the build; these are not byte-identical, so
they are found on the canonical clips themselves: a fingerprint per clip (its length, and its
hips-relative joint positions and root track at KEY_FRAMES evenly spaced frames) finds
candidates with a radius search among clips of the same length, and each candidate pair is then
verified on every frame: mean hips-relative joint distance under POSE_TOL_M and mean root
distance under ROOT_TOL_M.  Measured on the sample corpus (each motion written in several
formats and rigs): the same motion's clips differ by 0.0-2.9 cm in pose and 0.0-6.1 cm at the
root, different motions of the same length by far more.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

KEY_FRAMES = 8
POSE_TOL_M = 0.05
ROOT_TOL_M = 0.10


@dataclass
class Print:
    """One clip's fingerprint and where to reread it."""
    row: int                     # index in the build's row order
    source: str                  # the input's content hash: clips of one input are never duplicates
    n_frames: int
    key: np.ndarray              # (KEY_FRAMES * 22 * 3,) float32


def fingerprint(joint_positions: np.ndarray, root: np.ndarray) -> np.ndarray:
    """(n, 63) joint positions and (n, 3) root -> the key-frame fingerprint."""
    jp = np.asarray(joint_positions, np.float32).reshape(len(joint_positions), -1, 3)
    idx = np.linspace(0, len(jp) - 1, KEY_FRAMES).round().astype(int)
    rel = jp[idx] - jp[idx, :1]
    return np.concatenate([rel.reshape(KEY_FRAMES, -1), np.asarray(root, np.float32)[idx]], axis=1).ravel()


def errors(a_jp: np.ndarray, a_root: np.ndarray, b_jp: np.ndarray, b_root: np.ndarray) -> tuple[float, float]:
    """(mean hips-relative joint distance, mean root distance) in metres over the common frames."""
    n = min(len(a_jp), len(b_jp))
    a = np.asarray(a_jp[:n], np.float32).reshape(n, -1, 3)
    b = np.asarray(b_jp[:n], np.float32).reshape(n, -1, 3)
    pose = float(np.linalg.norm((a - a[:, :1]) - (b - b[:, :1]), axis=-1).mean())
    root = float(np.linalg.norm(np.asarray(a_root[:n]) - np.asarray(b_root[:n]), axis=-1).mean())
    return pose, root


def find(prints: list[Print], load: Callable[[int], tuple[np.ndarray, np.ndarray]]) -> list[dict]:
    """Verified near-duplicate pairs {"a", "b", "pose_m", "root_m"} (a < b in row order), from the
    fingerprints and `load(row) -> (joint_positions, root)` for the frame-by-frame check."""
    from sklearn.neighbors import NearestNeighbors
    by_len: dict[int, list[Print]] = {}
    for p in prints:
        by_len.setdefault(p.n_frames, []).append(p)
    pairs = []
    for _, group in sorted(by_len.items()):
        if len(group) < 2:
            continue
        keys = np.stack([p.key for p in group])
        points = keys.shape[1] // 3
        # radius on the RMS per point at twice the pose tolerance: a generous first pass
        radius = 2 * POSE_TOL_M * np.sqrt(points)
        nn = NearestNeighbors(radius=radius).fit(keys)
        for i, hits in enumerate(nn.radius_neighbors(keys, return_distance=False)):
            for j in hits:
                if j <= i or group[i].source == group[j].source:
                    continue
                a, b = group[i], group[j]
                pose, root = errors(*load(a.row), *load(b.row))
                if pose < POSE_TOL_M and root < ROOT_TOL_M:
                    lo, hi = sorted((a.row, b.row))
                    pairs.append({"a": lo, "b": hi, "pose_m": round(pose, 4), "root_m": round(root, 4)})
    return sorted(pairs, key=lambda d: (d["a"], d["b"]))


def first_of_sets(pairs: list[dict]) -> dict[int, int]:
    """row -> the first row of its duplicate set, for every row of a set but its first (the one
    kept), sets being the connected pairs."""
    parent: dict[int, int] = {}

    def find(i: int) -> int:
        parent.setdefault(i, i)
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i
    for p in pairs:
        a, b = find(p["a"]), find(p["b"])
        if a != b:
            parent[max(a, b)] = min(a, b)
    return {i: find(i) for i in list(parent) if find(i) != i}
