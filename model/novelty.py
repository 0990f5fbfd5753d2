"""How far a generated clip is from its reference, from the training clips and from another
sample of the same reference, in metres, and the matched copy that a generator must beat.

Every distance is on hip-relative joint positions from FK (the hips at the origin in every
frame; no rotation alignment: each clip starts facing +Z, so headings agree at the start), as
the mean over frames and joints of the Euclidean distance.  Clips of one length are compared
frame by frame; clips of different lengths (retrieval, the nearest training clip) are first
resampled in time to RESAMPLED frames each, so a slower take of the same motion still compares.

The matched copy is the reference plus a smooth (time-correlated) rotation perturbation, scaled
per reference so that it lies exactly as far from its reference as the generator's sample: at
equal distance, a generator whose deviation is plausible variation must look at least as real
and as recognisable as a perturbed copy does (model.report.verdict).  Pure functions, numpy and
scipy only.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from animgan.core import skeleton as sk
from animgan.ops import kinematics

RESAMPLED = 32  # frames a clip is resampled to for comparing clips of different lengths
SMOOTH_S = 0.4  # the perturbation's time scale: Gaussian sigma in seconds (slower than a step)
ALIGNMENT = (
    "hip-relative FK positions (hips at the origin each frame, no rotation alignment), mean joint "
    "distance over frames; clips of different lengths resampled to 32 frames"
)

_J = {n: k for k, n in enumerate(sk.JOINTS)}
PARTS: dict[str, tuple[int, ...]] = {
    "hands": (_J["LeftHand"], _J["RightHand"]),
    "arms": tuple(_J[f"{s}{j}"] for s in ("Left", "Right") for j in ("Shoulder", "Arm", "ForeArm")),
    "legs": tuple(_J[f"{s}{j}"] for s in ("Left", "Right") for j in ("UpLeg", "Leg", "Foot", "ToeBase")),
    "spine": (_J["Spine"], _J["Chest"], _J["Neck"], _J["Head"]),
}


def hip_relative(rotations: np.ndarray, root: np.ndarray) -> np.ndarray:
    """(T, J, 3) joint positions with the hips at the origin in every frame."""
    pos = kinematics.forward_kinematics(np.asarray(rotations, np.float64), np.asarray(root, np.float64))
    return pos - pos[:, :1]


def resample(pos: np.ndarray, n: int = RESAMPLED) -> np.ndarray:
    """`pos` (T, J, 3) linearly resampled to n frames spanning the same time."""
    t = len(pos)
    if t == n:
        return pos
    x = np.linspace(0.0, t - 1.0, n)
    i = np.minimum(np.floor(x).astype(int), t - 2) if t > 1 else np.zeros(n, int)
    w = (x - i)[:, None, None] if t > 1 else np.zeros((n, 1, 1))
    return pos[i] * (1 - w) + pos[np.minimum(i + 1, t - 1)] * w


def distance(a: np.ndarray, b: np.ndarray, joints: tuple[int, ...] | None = None) -> float:
    """Mean joint distance (m) between hip-relative clips a, b (T, J, 3); resampled when their
    lengths differ.  `joints`: only these."""
    if len(a) != len(b):
        a, b = resample(a), resample(b)
    d = np.linalg.norm(a - b, axis=-1)
    return float((d if joints is None else d[:, list(joints)]).mean())


def part_errors(sample: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """The distance to the reference per body part (PARTS), in metres."""
    return {name: distance(sample, ref, joints) for name, joints in PARTS.items()}


def train_bank(clips: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """(N, RESAMPLED, J, 3): the training clips (rotations, root), hip-relative and resampled,
    for nearest_train."""
    return (
        np.stack([resample(hip_relative(r, p)) for r, p in clips])
        if clips
        else np.zeros((0, RESAMPLED, sk.N_JOINTS, 3))
    )


def nearest_train(sample: np.ndarray, bank: np.ndarray) -> float:
    """The distance (m) from hip-relative `sample` to the nearest clip of `bank` (train_bank):
    how far the sample is from anything the generator was trained on."""
    if not len(bank):
        return float("nan")
    s = resample(sample)
    return float(np.linalg.norm(bank - s[None], axis=-1).mean(axis=(1, 2)).min())


def smooth_pattern(n_frames: int, fps: float, rng: np.random.Generator) -> np.ndarray:
    """(T, J, 3) rotation vectors of unit RMS angle, smooth in time (Gaussian, SMOOTH_S), one
    independent draw per joint and axis: the shape of a perturbation, scaled by the caller."""
    x = rng.normal(size=(n_frames, sk.N_JOINTS, 3))
    if n_frames > 1:
        x = gaussian_filter1d(x, sigma=max(SMOOTH_S * fps, 0.5), axis=0, mode="nearest")
    return x / max(float(np.sqrt((np.linalg.norm(x, axis=-1) ** 2).mean())), 1e-12)


def perturb(rotations: np.ndarray, pattern: np.ndarray, angle: float) -> np.ndarray:
    """Local rotations (T, J, 4) w, x, y, z, each turned by `angle` x the pattern's rotation vector."""
    q = np.asarray(rotations, np.float64).reshape(-1, 4)
    r = Rotation.from_quat(q[:, [1, 2, 3, 0]]) * Rotation.from_rotvec((pattern * angle).reshape(-1, 3))
    out = r.as_quat()[:, [3, 0, 1, 2]]
    out *= np.where((out * q).sum(-1, keepdims=True) < 0, -1.0, 1.0)  # the input's sign: continuous in time
    return out.reshape(np.shape(rotations))


def matched_copy(
    rotations: np.ndarray, root: np.ndarray, target_m: float, fps: float, rng: np.random.Generator, steps: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """The reference (rotations, root) turned by a smooth perturbation whose size is chosen (by
    bisection on its angle) so the copy lies `target_m` from the reference, as `distance`
    measures it; the root track is the reference's (as STC-GAN's samples keep it)."""
    ref = hip_relative(rotations, root)
    pattern = smooth_pattern(len(rotations), fps, rng)
    lo, hi = 0.0, np.pi
    if not target_m > 0:
        return np.asarray(rotations, np.float64), np.asarray(root, np.float64)
    for _ in range(steps):  # the distance grows with the angle over this range, near enough for a bisection
        mid = 0.5 * (lo + hi)
        d = distance(hip_relative(perturb(rotations, pattern, mid), root), ref)
        lo, hi = (mid, hi) if d < target_m else (lo, mid)
    return perturb(rotations, pattern, 0.5 * (lo + hi)), np.asarray(root, np.float64)
