"""Bounds on a source's numbers, shared by every format and adapter: the frame rates a source may
have, and the magnitudes past which a rotation or a position is corrupt data, not motion.

Each check returns why a value is out of bounds (one line, for the reader's refusal, which names
the file) or None; the caller raises its own error type.
"""

from __future__ import annotations

import math

import numpy as np

# Source frame rates read, in frames per second.  The slowest: one frame a second, already five
# output frames interpolated between two source frames at the default 5 fps (1-5 fps keyframe
# exports still read, with the BVH adapter's warning).  The fastest: 10 kHz, the top of
# high-speed optical systems (Qualisys, Vicon at reduced resolution) and the bound the Vicon
# and CSV readers already had.  Past either end a rate is a unit slip or corrupt data: a BVH
# Frame Time of 1e-300 s made the anti-alias filter's matrix singular.
MIN_FPS = 1.0
MAX_FPS = 10_000.0

# A rotation (an Euler channel, an axis angle) beyond a million degrees (2,800 turns; unwrapped
# spins stay far below) is corrupt: float64 still resolves 1e-10 degrees there, while at 1e308
# the angle's sine and cosine are noise (read as a 5 cm glitch on one frame).
MAX_ROTATION_DEG = 1e6
MAX_ROTATION_RAD = math.radians(MAX_ROTATION_DEG)
# A position 10 km from the origin is corrupt data (or a wrong unit).  In a file's own unit the
# bound is 1e7: 10 km even in millimetres, the smallest unit any source here uses; below it no
# sum or product the kinematics make can overflow.
MAX_POSITION_M = 1e4
MAX_FILE_UNITS = 1e7

ROWS_AT_ONCE = 1 << 16  # rows of a large array tested at a time: the tests' temporaries stay small


def rate_problem(fps: float, what: str = "frame rate") -> str | None:
    """Why `fps` (frames per second) is not a usable source rate, or None when it is."""
    if MIN_FPS <= fps <= MAX_FPS:  # NaN fails both comparisons
        return None
    return f"{what} {fps:g} fps is not a usable rate (must be {MIN_FPS:g}-{MAX_FPS:g} fps)"


def frame_time_problem(seconds: float, what: str = "Frame Time") -> str | None:
    """Why a time per frame (seconds) is not a usable source rate, or None when it is."""
    if 1.0 / MAX_FPS <= seconds <= 1.0 / MIN_FPS:
        return None
    return f"{what} {seconds:g} s is not a usable rate (must give {MIN_FPS:g}-{MAX_FPS:g} fps)"


def times_problem(times: np.ndarray, what: str = "frame times") -> str | None:
    """Why increasing frame times (seconds) give no usable rate, or None: both the median step
    (the rate the source runs at) and the mean step over the whole span (what resampling makes
    frames for) must be within the rate bounds."""
    t = np.asarray(times, dtype=np.float64)
    if len(t) < 2:
        return None
    # an overflowing difference (times near +-1e308) is inf, which the bounds refuse
    with np.errstate(over="ignore", invalid="ignore"):
        typical = float(np.median(np.diff(t)))
        mean = float((t[-1] - t[0]) / (len(t) - 1))
    for step, which in ((typical, "typical"), (mean, "mean")):
        if not 1.0 / MAX_FPS <= step <= 1.0 / MIN_FPS:
            return (
                f"{what} put frames {step:g} s apart (the {which} step): not a usable rate "
                f"(must give {MIN_FPS:g}-{MAX_FPS:g} fps)"
            )
    return None


def first_over(values: np.ndarray, bound: float | np.ndarray) -> tuple[int, ...] | None:
    """The index of the first value of `values` beyond +-`bound` (a number, or one per column
    of a 2-D array), or None; NaN is not over (gaps are the readers' to judge).  A block of
    rows at a time, so a take-sized array costs no take-sized temporaries."""
    v = np.asarray(values)
    if v.ndim == 0:
        return () if abs(float(v)) > np.max(bound) else None
    low = -np.asarray(bound)
    for a in range(0, len(v), ROWS_AT_ONCE):
        block = v[a : a + ROWS_AT_ONCE]
        # the block's extremes first (fmax/fmin skip NaN): 4x faster than testing every value,
        # which only a block holding an absurd one needs
        if (np.fmax.reduce(block, axis=0) > bound).any() or (np.fmin.reduce(block, axis=0) < low).any():
            over = (block > bound) | (block < low)
            at = np.unravel_index(int(np.argmax(over)), over.shape)
            return (a + int(at[0]), *map(int, at[1:]))
    return None
