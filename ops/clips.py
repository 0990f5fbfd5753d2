"""A take's retargeted motion -> canonical clips: resampled, split, normalised, identified."""

from __future__ import annotations

import hashlib

import numpy as np

from animgan.core import limits
from animgan.core import skeleton as sk
from animgan.core.motion import SPLIT_SHARES, Clip, Take
from animgan.ops import contacts, kinematics, resample, retarget
from animgan.ops import quaternion as quat

MAX_FRAMES = 300
MIN_FRAMES = 2
MAX_GAP_S = 0.5  # gaps in a point's track up to this long are interpolated
MAX_DIG_M = 0.02  # how far an ankle or ball may sink into the floor standing the feet flat
SPLITS = SPLIT_SHARES


class ClipError(ValueError):
    pass


def fill_gaps(track: np.ndarray, times: np.ndarray, max_gap_s: float = MAX_GAP_S) -> np.ndarray:
    """Linearly interpolate NaN runs no longer than `max_gap_s` in a (T, 3) track."""
    bad = np.isnan(track).any(axis=1)
    if not bad.any() or bad.all():
        return track
    out = track.copy()
    good = ~bad
    # run boundaries of the missing stretches
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.view(np.int8), [0]])))
    for start, stop in zip(edges[::2], edges[1::2]):
        if start == 0 or stop == len(track):
            continue  # leading/trailing gaps are not bridged
        if times[stop] - times[start - 1] <= max_gap_s:
            for c in range(3):
                out[start:stop, c] = np.interp(times[start:stop], times[good], track[good, c])
    return out


def present_runs(present: np.ndarray, times: np.ndarray, max_gap_s: float = MAX_GAP_S) -> list[tuple[int, int]]:
    """[a, b) frame ranges that start and end on present frames, cut where the frames are missing
    for longer than `max_gap_s` (what fill_gaps cannot bridge, by the same time test)."""
    idx = np.flatnonzero(present)
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(times[idx]) > max_gap_s)
    starts = np.concatenate([[idx[0]], idx[cut + 1]])
    stops = np.concatenate([idx[cut], [idx[-1]]]) + 1
    return [(int(a), int(b)) for a, b in zip(starts, stops)]


def split_of(key: str) -> str:
    """Deterministic train/val/test assignment from a take key (80/10/10)."""
    u = int(hashlib.sha256(key.encode()).hexdigest()[:8], 16) / 2**32
    return next(name for name, hi in SPLITS if u < hi)


def seq_id(source_sha256: str, track: int, clip_index: int) -> str:
    return hashlib.sha256(f"{source_sha256}:{track}:{clip_index}".encode()).hexdigest()[:20]


def chunk_bounds(n: int, max_frames: int = MAX_FRAMES) -> list[tuple[int, int]]:
    """Cut n frames into the fewest consecutive pieces of at most max_frames, of equal length
    (within one frame), so no piece is a short leftover."""
    k = max(1, -(-n // max_frames))
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def normalise(
    rotations: np.ndarray, root: np.ndarray, planted: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Put the root over the origin, feet on the ground, facing +Z at the first frame.

    The floor: with `planted` ((T, 2) bool, the frames where the source's left/right foot stands
    on its floor: ops.contacts.source_contacts), the height that stands those feet flat (median
    over them), lowered where that would put an ankle or ball more than MAX_DIG_M into it;
    otherwise the lowest foot point of the clip.  The lowest point alone floats a clip whose
    canonical foot, longer than the source's, digs its toes in at push-off (Bandai walks stood
    9 cm up)."""
    r0 = quat.to_matrix(rotations[0, 0])
    fwd = r0 @ np.array([0.0, 0.0, 1.0])
    heading = np.arctan2(fwd[0], fwd[2])
    turn = quat.yaw(-heading)
    rot = rotations.copy()
    rot[:, 0] = quat.multiply(turn, rot[:, 0])
    m = quat.to_matrix(turn)
    pos = (root - np.array([root[0, 0], 0.0, root[0, 2]])) @ m.T
    joints = kinematics.forward_kinematics(rot, pos, with_end_sites=True)
    if planted is not None and planted.any():
        floor = float(np.median(contacts.height_above_stance(joints)[planted]))
        lowest = float(joints[:, list(sk.FOOT_JOINTS), 1].min())
        pos[:, 1] -= min(floor, lowest + MAX_DIG_M)
    else:
        feet = list(sk.FOOT_JOINTS) + [
            sk.N_JOINTS + k for k, j in enumerate(sk.END_SITES) if sk.JOINTS[j].endswith("ToeBase")
        ]
        pos[:, 1] -= joints[:, feet, 1].min()
    return quat.make_continuous(rot), pos


RESAMPLE_VALUES = 1 << 18  # source-rate float64 values low-passed at once (2 MB; a 3,000-frame take in one pass)


def _resampled(
    take: Take, names: list[str], times: np.ndarray, fps: float = resample.TARGET_FPS
) -> tuple[np.ndarray, np.ndarray]:
    """The gap-filled points `names` at `fps`: (new times, (T', len(names), 3)).

    A few points at a time: the low-pass makes several source-rate copies of what it filters,
    and filtering every point at once peaked at 3.7x the take's points (330 MB on a 93 MB BVH).
    Each column is filtered and interpolated on its own, so the grouping changes no value."""
    per = max(1, RESAMPLE_VALUES // (3 * len(times)))
    new_t: np.ndarray | None = None
    parts: list[np.ndarray] = []
    for k in range(0, len(names), per):
        stack = np.stack(
            [fill_gaps(np.asarray(take.points[n], dtype=np.float64), times) for n in names[k : k + per]], axis=1
        )
        new_t, pts = resample.resample(stack, times, take.source_fps, fps)
        parts.append(pts)
    if new_t is None:  # no names: nothing to resample
        raise ValueError("no points to resample")
    return new_t, parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)


def take_to_clips(
    take: Take, max_frames: int = MAX_FRAMES, min_frames: int = MIN_FRAMES, fps: float = resample.TARGET_FPS
) -> list[Clip]:
    """Retarget a take onto the canonical skeleton and cut it into normalised clips at `fps`
    (the method's 5 by default) of at most `max_frames` frames."""
    times = np.asarray(take.times, dtype=np.float64)
    if times.ndim != 1 or len(times) < 1 or not np.all(np.diff(times) > 0):
        raise ClipError("frame times must be strictly increasing")
    # each adapter checks the rate it reads; this holds for any take (a singular filter otherwise)
    why = limits.rate_problem(take.source_fps, "the source rate") or limits.times_problem(times)
    if why:
        raise ClipError(why)
    names = [n for n in retarget.BODY_POINTS if n in take.points]
    # gap filling keeps a track's finite values, so the raw points answer this
    if not any(np.isfinite(take.points[n]).any() for n in retarget.REQUIRED if n in names):
        raise ClipError("no frame has the required body points")
    new_t, pts = _resampled(take, names, times, fps)
    if len(new_t) < min_frames:
        raise ClipError(
            f"take too short: {times[-1] - times[0]:.2f} s gives {len(new_t)} frame(s) "
            f"at {fps:g} fps (need {min_frames})"
        )
    points = {n: pts[:, i] for i, n in enumerate(names)}
    # both measured on the resampled points the clip is made of (the low-pass blurs a stance)
    pitch = take.foot_pitch if take.foot_pitch is not None else retarget.flat_foot_pitch(points)
    planted = contacts.source_contacts(points, fps)
    toes_measured = all(s + "ToeEnd" in points for s in ("Left", "Right"))
    rotations, hips = retarget.solve(points, foot_pitch=pitch)
    scale = retarget.CANONICAL_LEG / retarget.leg_length(take.points)
    root = hips * scale
    prov = take.provenance
    bounds = chunk_bounds(len(new_t), max_frames)
    clips = []
    for i, (a, b) in enumerate(bounds):
        if b - a < min_frames:
            continue
        rot, pos = normalise(rotations[a:b], root[a:b], planted[a:b])
        if not toes_measured:
            rot = quat.make_continuous(contacts.level_toes(rot, pos))
        clips.append(
            Clip(
                seq_id=seq_id(prov.source_sha256, prov.track, i),
                rotations=rot.astype(np.float32),
                root_position=pos.astype(np.float32),
                start_time=float(new_t[a] - times[0]),
                clip_index=i,
                n_clips_in_take=len(bounds),
                source_fps=float(take.source_fps),
                provenance=prov,
                fps=float(fps),
                split=split_of(prov.source_sha256),
            )
        )
    return clips
