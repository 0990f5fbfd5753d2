"""A canonical clip played at another frame rate over the same duration (the exports' `--fps`):
rotations by slerp between neighbouring frames, the hips position by a cubic spline.

Unlike `ops.resample` (the build's low-pass and decimation of source takes to the data set's
rate) this only interpolates: it is for showing a finished clip at an animator's rate (30 fps
to scrub), not for making training data."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from animgan.ops.quaternion import make_continuous, normalize

# below this sin(angle) the two quaternions are the same rotation to float precision: lerp
# instead of dividing by ~0
_SLERP_LINEAR_BELOW = 1e-6


def retimed_frame_count(n_frames: int, fps_in: float, fps_out: float) -> int:
    """Frames covering the same duration at `fps_out`, first and last frame kept."""
    if not (np.isfinite(fps_in) and np.isfinite(fps_out) and fps_in > 0 and fps_out > 0):
        raise ValueError(f"frame rates {fps_in}, {fps_out}: both must be above 0")
    return int(round((n_frames - 1) * fps_out / fps_in)) + 1 if n_frames > 0 else 0


def source_positions(n_frames: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """For each output frame k, the source frame i it starts from and the fraction u (0 <= u < 1)
    of the way to frame i + 1: k spans (n_frames - 1) / (n_out - 1) source frames.  Worked out in
    integers, so an output frame at a source instant (every 6th at 5 -> 30 fps) has u == 0
    exactly and copies that frame instead of landing 1e-16 short of it."""
    if n_out == 1:
        return np.zeros(1, dtype=np.int64), np.zeros(1)
    i, r = np.divmod(np.arange(n_out, dtype=np.int64) * (n_frames - 1), n_out - 1)
    last = i == n_frames - 1  # the last frame: start from the last segment at u = 1
    i[last], r[last] = n_frames - 2, n_out - 1
    return i, r / (n_out - 1)


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (..., 4) by u (broadcast over the
    quaternion axis), along the shorter arc."""
    u = np.asarray(u, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # q and -q are one rotation: take the short way round
    theta = np.arccos(np.clip(np.abs(dot), 0.0, 1.0))
    s = np.sin(theta)
    near = s < _SLERP_LINEAR_BELOW
    safe = np.where(near, 1.0, s)
    w0 = np.where(near, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(near, u, np.sin(u * theta) / safe)
    return normalize(w0 * q0 + w1 * q1)


def retime_clip(
    rotations: np.ndarray, root_position: np.ndarray, fps_in: float, fps_out: float
) -> tuple[np.ndarray, np.ndarray]:
    """A clip (local rotations (T, J, 4) w, x, y, z; hips position (T, 3)) sampled at `fps_out`
    instead of `fps_in`: retimed_frame_count(T, ...) frames, the first and last kept, evenly
    spread over the same duration (exactly 1/fps_out apart when (T - 1) * fps_out / fps_in is
    whole, as at 5 -> 30 fps; else within half an output frame over the clip).  Rotations are
    slerped between the two neighbouring frames and stay sign-continuous; the root follows a
    cubic spline through every frame (no corners where a linear path would turn).  float64."""
    q = np.asarray(rotations, dtype=np.float64)
    root = np.asarray(root_position, dtype=np.float64)
    n = len(q)
    n_out = retimed_frame_count(n, fps_in, fps_out)
    if n < 2 or n_out == n:
        return q.copy(), root.copy()
    # sign-continuous with each joint's first frame as given, so every kept frame is the input's
    # own quaternion and no segment is slerped the long way
    first = np.sign(np.sum(make_continuous(q[:1]) * q[:1], axis=-1, keepdims=True))
    q = make_continuous(q) * first
    i, u = source_positions(n, n_out)
    rot = slerp(q[i], q[i + 1], np.broadcast_to(u[:, None], (n_out, q.shape[1])))
    t_out = (i + u) / fps_in
    return rot, CubicSpline(np.arange(n) / fps_in, root, axis=0)(t_out)
