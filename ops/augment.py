"""Clip operators for data augmentation and synthetic hard negatives (paper, Implementation
Details).  Pure numpy on canonical clips: rotations (T, 21, 4) local unit quaternions (w, x, y, z)
and root positions (T, 3).  Every operator returns new arrays and keeps quaternions unit and
sign-continuous over time.

Augmentation (plausible new motion): `mutate`, `crossover`, `halve`, `mirror`.
Hard negatives (implausible motion for the discriminator): `reverse_rotation`, `large_noise`,
`bounce`.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import convolve1d
from scipy.spatial.transform import Rotation

from animgan.core import skeleton as sk
from animgan.ops import quaternion as quat

NON_ROOT: tuple[int, ...] = tuple(range(1, sk.N_JOINTS))
# Reflection across the sagittal (YZ) plane, x -> -x.  A rotation R becomes S R S; for a
# quaternion that keeps w and the x component and negates y and z (the axis is a pseudovector).
_REFLECT_Q = np.array([1.0, 1.0, -1.0, -1.0])
_REFLECT_P = np.array([-1.0, 1.0, 1.0])


def _as_quat(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors (radians) -> (..., 4) quaternions (w, x, y, z)."""
    shape = rotvec.shape[:-1]
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat(scalar_first=True).reshape(*shape, 4)


def _as_rotvec(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions -> (..., 3) shortest-arc rotation vectors (angle <= pi)."""
    shape = q.shape[:-1]
    return Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_rotvec().reshape(*shape, 3)


def _finish(q: np.ndarray) -> np.ndarray:
    return quat.make_continuous(quat.normalize(q)).astype(np.float32)


def _joints(joints: tuple[int, ...] | list[int] | None, default: tuple[int, ...]) -> np.ndarray:
    return np.asarray(default if joints is None else joints, dtype=int)


def gaussian_kernel(sigma_frames: float) -> np.ndarray:
    """Normalised Gaussian kernel, truncated at 4 sigma."""
    r = max(1, int(np.ceil(4 * sigma_frames)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    w = np.exp(-0.5 * (x / sigma_frames) ** 2)
    return w / w.sum()


def smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], sigma: float, smooth_frames: float) -> np.ndarray:
    """Gaussian noise low-passed along axis 0, rescaled so each sample still has std `sigma`
    (filtering white noise with kernel w divides its std by 1/||w||)."""
    white = rng.standard_normal(shape)
    if smooth_frames <= 0 or shape[0] < 2:
        return sigma * white
    w = gaussian_kernel(smooth_frames)
    return sigma / np.linalg.norm(w) * convolve1d(white, w, axis=0, mode="reflect")


def perturb(rot: np.ndarray, noise_rad: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Compose each selected joint's local rotation with a rotation-vector perturbation,
    q' = q * exp(n): noise in the joint's own frame, which keeps 'additive' meaningful on SO(3)."""
    out = np.asarray(rot, dtype=np.float64).copy()
    out[:, joints] = quat.multiply(out[:, joints], _as_quat(noise_rad))
    return _finish(out)


def mutate(
    rot: np.ndarray,
    rng: np.random.Generator,
    sigma_deg: float = 5.0,
    smooth_frames: float = 2.0,
    joints: tuple[int, ...] | None = None,
) -> np.ndarray:
    """Small, temporally smooth additive rotation noise on every joint but the root (the root
    orientation is left alone so heading and root trajectory stay consistent).  `sigma_deg` is the
    std of each rotation-vector component; `smooth_frames` the Gaussian low-pass width in frames
    (2 frames = 0.4 s at 5 fps: a slow wobble, not jitter)."""
    j = _joints(joints, NON_ROOT)
    rot = np.asarray(rot)
    noise = smooth_noise(rng, (len(rot), len(j), 3), np.deg2rad(sigma_deg), smooth_frames)
    return perturb(rot, noise, j)


def crossover(
    a_rot: np.ndarray,
    a_root: np.ndarray,
    b_rot: np.ndarray,
    b_root: np.ndarray,
    start_a: int = 0,
    start_b: int = 0,
    n_frames: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Upper body (UPPER_BODY: spine, head, arms) of clip `a` on the lower body (LOWER_BODY:
    hips orientation, legs) and root trajectory of clip `b`.

    Time alignment: both are cropped to a common window (`n_frames`, default the most both have
    from their start frames) instead of being time-warped, so neither half changes speed: a
    resampled 38-frame jump played over 188 frames would no longer be a jump.  The local upper
    body rotations are copied unchanged, so they ride on `b`'s hips."""
    a_rot, b_rot = np.asarray(a_rot), np.asarray(b_rot)
    avail = min(len(a_rot) - start_a, len(b_rot) - start_b)
    n = avail if n_frames is None else min(n_frames, avail)
    if start_a < 0 or start_b < 0 or n < 1:
        raise ValueError(f"crossover window empty (start_a={start_a}, start_b={start_b}, n={n})")
    out = np.array(b_rot[start_b : start_b + n], dtype=np.float32)
    up = list(sk.UPPER_BODY)
    out[:, up] = a_rot[start_a : start_a + n, up]
    # each joint's track comes whole from one sign-continuous parent: no renormalising needed,
    # so both halves are kept bit for bit
    return out, np.array(b_root[start_b : start_b + n], dtype=np.float32)


def power(rot: np.ndarray, t: float, joints: np.ndarray) -> np.ndarray:
    """Slerp from the identity (rest pose) towards each selected joint's rotation by t."""
    out = np.asarray(rot, dtype=np.float64).copy()
    out[:, joints] = _as_quat(t * _as_rotvec(out[:, joints]))
    return _finish(out)


def halve(rot: np.ndarray, t: float = 0.5, joints: tuple[int, ...] | None = None) -> np.ndarray:
    """Halfway between the rest pose and the pose, per joint (shortest arc).  The root orientation
    is kept: halving it would halve the heading changes and tilt the body away from the root
    trajectory, which stays as it was."""
    return power(rot, t, _joints(joints, NON_ROOT))


def mirror(rot: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left/right mirror across the sagittal plane (x -> -x in the canonical frame).

    Each joint takes its mirror partner's local rotation, reflected (S R S).  Because the rest
    offsets are mirror-symmetric (OFFSETS[MIRROR[j]] == S OFFSETS[j]) the forward kinematics of
    the result are exactly the reflected, left/right-swapped positions of the original."""
    rot = np.asarray(rot)
    out = rot[:, list(sk.MIRROR)] * _REFLECT_Q  # a sign change per component: stays continuous
    return out.astype(np.float32), (np.asarray(root) * _REFLECT_P).astype(np.float32)


def mirror_positions(positions: np.ndarray) -> np.ndarray:
    """World joint positions (T, 21, 3) reflected and left/right swapped (what `mirror` must give)."""
    return np.asarray(positions)[:, list(sk.MIRROR)] * _REFLECT_P


# ---- hard negatives ---------------------------------------------------------------------------


def reverse_rotation(rot: np.ndarray, joints: tuple[int, ...] | None = None) -> np.ndarray:
    """Joint rotation reversal: each selected joint's local rotation is inverted (q -> conj(q)),
    the same angle about the opposite axis, so knees and elbows bend the wrong way and the spine
    bends back instead of forward.  The root is not reversed by default (its rotation carries the
    heading, and reversing it only turns the character).  Applying it twice is the identity."""
    j = _joints(joints, NON_ROOT)
    out = np.array(rot, dtype=np.float32)
    out[:, j, 1:] *= -1.0  # conj keeps the dot products of consecutive frames: still continuous
    return out


def large_noise(
    rot: np.ndarray, rng: np.random.Generator, sigma_deg: float = 60.0, joints: tuple[int, ...] | None = None
) -> np.ndarray:
    """Large white (unsmoothed) additive rotation noise on every joint but the root: poses out of
    the joint ranges and frame-to-frame jitter no body can produce."""
    j = _joints(joints, NON_ROOT)
    rot = np.asarray(rot)
    noise = smooth_noise(rng, (len(rot), len(j), 3), np.deg2rad(sigma_deg), 0.0)
    return perturb(rot, noise, j)


def bounce_index(n: int) -> np.ndarray:
    """Frame order of a halfway bounce of n frames: 0 .. m, then back m-1 .. 0, m = ceil(n/2)-1.
    The result has n frames for odd n and n - 1 for even n, and is symmetric about frame m."""
    h = (n + 1) // 2
    return np.concatenate([np.arange(h), np.arange(h - 2, -1, -1)]).astype(int)


def bounce(rot: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Halfway bouncing: play to the middle, then the first half backwards.  Every pose is real,
    but the motion stops dead and reverses (a walk goes backwards with a forward gait)."""
    idx = bounce_index(len(rot))
    # replaying the same quaternions backwards keeps consecutive dot products: still continuous
    return np.asarray(rot, dtype=np.float32)[idx], np.asarray(root, dtype=np.float32)[idx]
