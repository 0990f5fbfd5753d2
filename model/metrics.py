"""Metrics of generated motion, as pure functions over arrays: feature-space FID, diversity and
multimodality (Action2Motion / ACTOR, docs/algorithms.md#generation-metrics) with bootstrap
intervals, and kinematic ones (DTW distance, speed, jitter, foot contact and skating, bone
lengths)."""

from __future__ import annotations

import numpy as np
from scipy import linalg

from animgan.core import skeleton as sk
from animgan.ops import contacts

FPS = 5.0  # the default rate; evaluate() uses the data set's


FOOT_JOINTS = (sk.INDEX["LeftFoot"], sk.INDEX["RightFoot"], sk.INDEX["LeftToeBase"], sk.INDEX["RightToeBase"])


CONTACT_MARGIN_M = contacts.CONTACT_HEIGHT_M  # a foot joint within 5 cm of its rest height is "on the ground"


def fid(a: np.ndarray, b: np.ndarray, eps: float = 1e-6) -> float:
    """Frechet distance of Gaussians fitted to feature sets a (N, D) and b (M, D):
    ||mu_a - mu_b||^2 + Tr(S_a + S_b - 2 (S_a S_b)^(1/2)), S = np.cov(rowvar=False).
    As pytorch-fid / the FID reference code do: when the product's square root is not finite, or
    its diagonal has an imaginary part above 1e-3 (singular covariances: fewer samples than
    feature dimensions), eps * I is added to both covariances; what imaginary part is left is
    numerical and dropped.  A set smaller than D gives a rank-deficient covariance: the value is
    defined but unreliable (the report says so)."""
    mu_a, mu_b = a.mean(0), b.mean(0)
    s_a, s_b = np.atleast_2d(np.cov(a, rowvar=False)), np.atleast_2d(np.cov(b, rowvar=False))

    def root(off: float) -> np.ndarray:
        eye = np.eye(len(s_a)) * off
        return linalg.sqrtm((s_a + eye) @ (s_b + eye))

    def bad(m: np.ndarray) -> bool:
        return not np.isfinite(m).all() or (np.iscomplexobj(m) and np.abs(np.diagonal(m).imag).max() > 1e-3)

    covmean = root(0.0)
    if bad(covmean):
        covmean = root(eps)
    if bad(covmean):
        raise ValueError(f"FID: no finite square root of the covariance product even with eps = {eps:g}")
    covmean = covmean.real
    d = mu_a - mu_b
    return float(d @ d + np.trace(s_a) + np.trace(s_b) - 2.0 * np.trace(covmean))


def diversity(feats: np.ndarray, rng: np.random.Generator, n_pairs: int = 200) -> float:
    """Div = (1/S_d) sum_i ||v_{a_i} - v_{b_i}||_2, a, b drawn uniformly with replacement over all
    motions, S_d = min(n_pairs, N) (fewer pairs for a small set)."""
    n = len(feats)
    if n < 2:
        return float("nan")
    s = min(n_pairs, n)
    a, b = rng.integers(0, n, s), rng.integers(0, n, s)
    return float(np.linalg.norm(feats[a] - feats[b], axis=1).mean())


def multimodality(feats: np.ndarray, labels: np.ndarray, rng: np.random.Generator, n_pairs: int = 20) -> float:
    """MM = (1/(C S_l)) sum_c sum_i ||v_{c,a_i} - v_{c,b_i}||_2 with S_l = n_pairs pairs drawn with
    replacement within each class c (a = b possible); classes with fewer than 2 motions are left out."""
    labels = np.asarray(labels)
    dists = []
    for c in np.unique(labels):
        idx = np.flatnonzero(labels == c)
        if len(idx) < 2:
            continue
        a, b = rng.choice(idx, n_pairs), rng.choice(idx, n_pairs)
        dists.append(np.linalg.norm(feats[a] - feats[b], axis=1))
    return float(np.concatenate(dists).mean()) if dists else float("nan")


def interval(values) -> dict:
    """Mean with a 95% normal interval over repeats: mean +- 1.96 std(ddof=1) / sqrt(n)."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=np.float64)
    if len(v) == 0:
        return {"mean": None, "lo": None, "hi": None, "n": 0}
    half = 1.96 * v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else 0.0
    return {"mean": float(v.mean()), "lo": float(v.mean() - half), "hi": float(v.mean() + half), "n": int(len(v))}


def dtw(a: np.ndarray, b: np.ndarray) -> float:
    """Dynamic time warping between trajectories a (Ta, J, 3) and b (Tb, J, 3) (or (T, D)):
    frame cost = mean over joints of the Euclidean distance; steps (1,0), (0,1), (1,1); the total
    cost is divided by max(Ta, Tb), so it reads as metres per frame.  Vectorised over anti-diagonals."""
    a = np.asarray(a, np.float64).reshape(len(a), -1, np.shape(a)[-1])
    b = np.asarray(b, np.float64).reshape(len(b), -1, np.shape(b)[-1])
    cost = np.linalg.norm(a[:, None] - b[None], axis=-1).mean(-1)  # (Ta, Tb)
    ta, tb = cost.shape
    acc = np.full((ta + 1, tb + 1), np.inf)
    acc[0, 0] = 0.0
    for d in range(2, ta + tb + 1):
        i = np.arange(max(1, d - tb), min(ta, d - 1) + 1)
        j = d - i
        acc[i, j] = cost[i - 1, j - 1] + np.minimum(np.minimum(acc[i - 1, j - 1], acc[i - 1, j]), acc[i, j - 1])
    return float(acc[ta, tb] / max(ta, tb))


def mean_speed(hiprel: np.ndarray, fps: float = FPS) -> float:
    """Mean joint speed (m/s) of hip-relative positions (T, J, 3): ||p_{t+1} - p_t|| * fps."""
    if len(hiprel) < 2:
        return float("nan")
    return float(np.linalg.norm(np.diff(hiprel, axis=0), axis=-1).mean() * fps)


def jitter(pos: np.ndarray, fps: float = FPS) -> float:
    """Mean jerk magnitude (m/s^3): ||third difference of world positions|| * fps^3, averaged
    over frames and joints (needs >= 4 frames)."""
    if len(pos) < 4:
        return float("nan")
    return float(np.linalg.norm(np.diff(pos, n=3, axis=0), axis=-1).mean() * fps**3)


_REST_HEIGHT = sk.rest_positions()[:, 1]


def foot_contact(pos: np.ndarray) -> float:
    """Fraction of (frame, ankle/toe joint) samples within CONTACT_MARGIN_M of the joint's rest height."""
    f = pos[:, FOOT_JOINTS]
    return float((f[..., 1] < (_REST_HEIGHT[list(FOOT_JOINTS)] + CONTACT_MARGIN_M)).mean())


def foot_skating(pos: np.ndarray, fps: float = FPS) -> float:
    """Mean horizontal speed (m/s) of the ankle and toe joints over frame pairs where the joint is
    within CONTACT_MARGIN_M (5 cm) of its rest height at both frames.  At 5 fps a pair spans 0.2 s,
    so a planted foot should move well under 0.1 m (0.5 m/s) even with contact blur; NaN when no
    foot is ever near the ground."""
    f = pos[:, FOOT_JOINTS]  # (T, 4, 3)
    near = f[..., 1] < (_REST_HEIGHT[list(FOOT_JOINTS)] + CONTACT_MARGIN_M)
    both = near[1:] & near[:-1]
    if len(f) < 2 or not both.any():
        return float("nan")
    v = np.linalg.norm(np.diff(f[..., [0, 2]], axis=0), axis=-1) * fps
    return float(v[both].mean())


_BONE_LEN = np.linalg.norm(sk.OFFSETS, axis=1)


_CHILD = np.array([j for j, p in enumerate(sk.PARENTS) if p >= 0])


_PARENT = np.array([sk.PARENTS[j] for j in _CHILD])


def bone_length_error(pos: np.ndarray) -> float:
    """max_t,j | ||p_j - p_parent(j)|| - ||OFFSETS[j]|| | in metres (0 by construction for FK)."""
    lengths = np.linalg.norm(pos[:, _CHILD] - pos[:, _PARENT], axis=-1)
    return float(np.abs(lengths - _BONE_LEN[_CHILD]).max())


def add_rotation_noise(rotations: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """The trivial baseline: N(0, sigma) on every quaternion component, renormalised."""
    q = rotations + rng.normal(0.0, sigma, rotations.shape)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)
