"""Keypoint tracks over time, as pure functions: people matched frame to frame, resampled by time, runs, smoothing.

Used by the 2D keypoint adapter (`animgan.adapters.openpose`: COCO-18 poses (18, 3) of x, y and
confidence, 0 where unseen) and the video adapter (`animgan.adapters.video`: `smooth`).
"""

from __future__ import annotations

import math

import numpy as np

from animgan.ops.pose2d import N_KP


def pose_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance of the points two poses (18, 3) both see, over a's size; inf if none shared."""
    both = (a[:, 2] > 0) & (b[:, 2] > 0)
    if not both.any():
        return math.inf
    seen = a[a[:, 2] > 0, :2]
    size = max(float(np.linalg.norm(seen.max(0) - seen.min(0))), 1e-6)
    return float(np.linalg.norm(a[both, :2] - b[both, :2], axis=1).mean() / size)


def track_people(
    times: np.ndarray, frames: list[np.ndarray], max_gap_s: float, max_dist: float = 0.5
) -> list[tuple[np.ndarray, np.ndarray]]:
    """People per frame -> tracks [(frame numbers (n,), poses (n, 18, 3))].  Sequential by nature:
    each frame's people join the nearest live track (Hungarian), or start one."""
    from scipy.optimize import linear_sum_assignment

    tracks: list[dict] = []
    for f, (t, people) in enumerate(zip(times, frames)):
        live = [k for k, tr in enumerate(tracks) if t - tr["t"] <= max_gap_s]
        taken = set()
        if len(people) and live:
            cost = np.array([[pose_distance(tracks[k]["last"], p) for p in people] for k in live])
            rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e9))
            for r, c in zip(rows, cols):
                if cost[r, c] <= max_dist:
                    tr = tracks[live[r]]
                    tr["frames"].append(f)
                    tr["poses"].append(people[c])
                    tr["last"], tr["t"] = people[c], t
                    taken.add(c)
        for c, p in enumerate(people):
            if c not in taken and (p[:, 2] > 0).any():
                tracks.append({"frames": [f], "poses": [p], "last": p, "t": t})
    return [(np.asarray(tr["frames"]), np.stack(tr["poses"])) for tr in tracks]


def resample_track(times: np.ndarray, poses: np.ndarray, fps: float, max_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A track (n, 18, 3) at `times` -> (new times, (m, 18, 3)) at `fps` by linear interpolation
    of each point over its seen frames; a point is missing (confidence 0) where its nearest seen
    frames are more than `max_gap_s` apart or it is outside them."""
    new_t = times[0] + np.arange(int(math.floor((times[-1] - times[0]) * fps + 1e-6)) + 1) / fps
    out = np.zeros((len(new_t), N_KP, 3))
    for k in range(N_KP):  # 18 points, each vectorised over time
        seen = poses[:, k, 2] > 0
        ts = times[seen]
        if len(ts) == 0:
            continue
        j = np.searchsorted(ts, new_t)
        lo, hi = np.clip(j - 1, 0, len(ts) - 1), np.clip(j, 0, len(ts) - 1)
        exact = np.isclose(ts[hi], new_t) | np.isclose(ts[lo], new_t)
        inside = (new_t >= ts[0] - 1e-9) & (new_t <= ts[-1] + 1e-9) & ((ts[hi] - ts[lo] <= max_gap_s) | exact)
        for c in range(2):
            out[:, k, c] = np.interp(new_t, ts, poses[seen, k, c])
        out[:, k, 2] = inside
        out[~inside, k, :2] = 0.0
    return new_t, out


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in a boolean mask (stop exclusive)."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.view(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def smooth(track: np.ndarray, window: int, order: int = 2) -> np.ndarray:
    """Savitzky-Golay over time on each finite run of a (T, ...) track; runs shorter than the
    window get the longest odd window that fits (or stay as they are)."""
    from scipy.signal import savgol_filter

    out = track.copy()
    good = np.isfinite(track.reshape(len(track), -1)).all(axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], good.view(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        w = min(window, (b - a) if (b - a) % 2 else (b - a) - 1)
        if w > order:
            out[a:b] = savgol_filter(track[a:b], w, order, axis=0)
    return out
