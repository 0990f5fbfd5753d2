"""The frame-by-frame check of candidate near-duplicate pairs (pipeline.duplicates): two canonical
clips are compared at the start offsets up to max_shift, the whole-frame one where their
heading-free features differ least and the quarter frames within half a frame of it, after the
turn about the vertical and the horizontal shift that best fit one onto the other.  Pairs of the
same two lengths are checked together (check), each pair's sums being its own to the bit."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

POSE_TOL_M = 0.03  # within one collection (same adapter and data set)
CROSS_POSE_TOL_M = 0.05  # across collections: another format's point set retargets a few cm apart
ROOT_TOL_M = 0.10
SHIFT_FRACTION = 0.1  # start offsets and length differences up to 10% of a clip (at least a frame)
SUBFRAME = (-0.5, -0.25, 0.25, 0.5)  # quarter frames either side of the best whole-frame offset
# A pair whose whole-frame feature bound is over this many pose tolerances is not fitted.  The
# bound is a lower bound of the pose error at whole-frame offsets only: a quarter-frame shift can
# bring a trimmed copy well below it.  Measured over the 619 pairs verified on the sample corpus
# and the re-exports of tests/test_duplicates_corpora.py: bound at most 3.7 cm (pose 1.5 cm), so
# 2x (6 cm within a collection, 10 cm across) keeps them all.  Against the earlier fixed 9 cm, a
# no-op rebuild of Bandai-Namco set 2 (630 clips, all one collection) took 15 s instead of 29 s,
# with the same 373 pairs found.
BOUND_MARGIN = 2.0
PRUNE_EPS_M = 1e-9  # slack on the lower bounds pairs are given up on (see check): far over rounding


def features(joint_positions: np.ndarray, root: np.ndarray) -> np.ndarray:
    """(n, 3 J) joint positions, (n, 3) root -> (n, 2 (J - 1) + 1) heading-free features."""
    jp = np.asarray(joint_positions, np.float64).reshape(len(joint_positions), -1, 3)
    rel = jp[:, 1:] - jp[:, :1]
    return np.concatenate(
        [rel[..., 1], np.hypot(rel[..., 0], rel[..., 2]), np.asarray(root, np.float64)[:, 1:2]], axis=1
    )


def max_shift(n_frames: int) -> int:
    """Frames of start offset (and of length difference) a copy of an n-frame clip may have."""
    return max(1, round(SHIFT_FRACTION * n_frames))


def _fit(
    a: np.ndarray, a_root: np.ndarray, b: np.ndarray, b_root: np.ndarray, ok: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """a (m, J, 3) and a_root (m, 3) against K versions of b taken as the same instants: b
    (K, m, J, 3), b_root (K, m, 3), ok (K, m) the frames each version has.  Per version: (mean
    hips-relative joint distance, mean root distance) over its frames, after the turn about the
    vertical and horizontal shift that best fit it onto a (least squares over every joint of
    every frame)."""
    w = ok.astype(np.float64)
    frames = w.sum(axis=1)
    joints = a.shape[1]
    wj = w[:, :, None, None]
    pa, pb = a[None, ..., [0, 2]], b[..., [0, 2]]
    p = pa - (wj * pa).sum(axis=(1, 2), keepdims=True) / (frames * joints)[:, None, None, None]
    q = pb - (wj * pb).sum(axis=(1, 2), keepdims=True) / (frames * joints)[:, None, None, None]
    cross = (wj[..., 0] * (q[..., 0] * p[..., 1] - q[..., 1] * p[..., 0])).sum(axis=(1, 2))
    dot = (wj * q * p).sum(axis=(1, 2, 3))
    th = np.arctan2(cross, dot)
    c, s = np.cos(th)[:, None, None], np.sin(th)[:, None, None]

    def turned(v: np.ndarray) -> np.ndarray:  # (K, ..., 3) turned by th about y
        c_, s_ = c.reshape((-1,) + (1,) * (v.ndim - 2)), s.reshape((-1,) + (1,) * (v.ndim - 2))
        return np.stack([c_ * v[..., 0] - s_ * v[..., 2], v[..., 1], s_ * v[..., 0] + c_ * v[..., 2]], axis=-1)

    rel_a, rel_b = a - a[:, :1], turned(b - b[:, :, :1])
    pose = (w * np.linalg.norm(rel_a[None] - rel_b, axis=-1).mean(axis=-1)).sum(axis=1) / frames
    d = a_root[None] - turned(b_root)
    shift = (w[..., None] * d).sum(axis=1) / frames[:, None]
    shift[:, 1] = 0.0  # the floor is each clip's own: no vertical shift
    root = (w * np.linalg.norm(d - shift[:, None], axis=-1)).sum(axis=1) / frames
    return pose, root


def _between(frames: np.ndarray, t: np.ndarray) -> np.ndarray:
    """frames (n, D) at fractional frame times t (any shape, within [0, n - 1]): Catmull-Rom, the
    cubic through each stretch's two frames with the slopes of their neighbours (ends repeated)."""
    n = len(frames)
    i = np.clip(np.floor(t).astype(int), 0, max(n - 2, 0))
    u = (t - i)[..., None]
    p0, p1 = frames[np.clip(i - 1, 0, n - 1)], frames[i]
    p2, p3 = frames[np.clip(i + 1, 0, n - 1)], frames[np.clip(i + 2, 0, n - 1)]
    return p1 + 0.5 * u * ((p2 - p0) + u * ((2 * p0 - 5 * p1 + 4 * p2 - p3) + u * (3 * (p1 - p2) + p3 - p0)))


@dataclass
class ClipArrays:
    """What the frame-by-frame check reads of one clip, worked out once per clip (find() keeps
    them while CLIP_CACHE_BYTES allow): the clip in float64, its features, and the clip and its
    features at every quarter frame (Catmull-Rom: a version of it at a start offset and its
    quarter frames is a subset of these rows)."""

    jp: np.ndarray  # (n, J, 3)
    root: np.ndarray  # (n, 3)
    feat: np.ndarray  # (n, 2 (J - 1) + 1): _features
    table: np.ndarray  # (4 (n - 1) + 1, 3 J + 3): joint positions and root at frame g / 4
    quarter: np.ndarray  # (4 (n - 1) + 1, 2 (J - 1) + 1): _features of table

    @classmethod
    def of(cls, joint_positions: np.ndarray, root: np.ndarray) -> ClipArrays:
        jp = np.asarray(joint_positions, np.float64).reshape(len(joint_positions), -1, 3)
        r = np.asarray(root, np.float64)
        n = len(jp)
        # _between works element by element: its rows at these times are, to the bit, what it
        # gives for any times on the quarter grid
        table = _between(np.concatenate([jp.reshape(n, -1), r], axis=1), np.arange(4 * max(n - 1, 0) + 1) / 4)
        return cls(jp, r, features(jp, r), table, features(table[:, :-3], table[:, -3:]))

    @property
    def nbytes(self) -> int:
        return sum(x.nbytes for x in (self.jp, self.root, self.feat, self.table, self.quarter))


@dataclass(frozen=True)
class Versions:
    """The versions of b, at some start offsets, that share enough frames with a.  The two
    lengths and the offsets alone decide them, so find() works each set out once (read-only)."""

    ok: np.ndarray  # (K, na) bool: the frames of a that b has
    okf: np.ndarray  # (K, na, 1) float64 ok
    offsets: np.ndarray  # (K,)
    frames: np.ndarray  # (K,) frames each version has
    at: np.ndarray  # (K, na) int: b's frames, in whole frames (rounded) for whole offsets, else in quarters

    @property
    def nbytes(self) -> int:
        return sum(x.nbytes for x in (self.ok, self.okf, self.offsets, self.frames, self.at))


def versions_of(na: int, nb: int, offsets: tuple[float, ...]) -> Versions:
    shift = max_shift(max(na, nb))
    need = max(2, max(na, nb) - shift - 1)
    t = np.arange(na)[None, :] + np.array(offsets)[:, None]
    ok = (t >= -1e-9) & (t <= nb - 1 + 1e-9)
    use = ok.sum(axis=1) >= need
    t, ok = np.clip(t[use], 0, nb - 1), ok[use]
    at = t.round() if all(o == round(o) for o in offsets) else np.rint(4 * t)  # t: on the quarter grid
    v = Versions(ok, ok.astype(np.float64)[..., None], np.array(offsets)[use], ok.sum(axis=1), at.astype(int))
    for x in (v.ok, v.okf, v.offsets, v.frames, v.at):
        x.flags.writeable = False
    return v


def _screen(pairs: list[tuple[ClipArrays, ClipArrays]], w: Versions, joints: int) -> tuple[np.ndarray, np.ndarray]:
    """The first step of the check, for pairs whose clips have the same two lengths (w: their
    whole-frame versions), all at once: per pair, the version (index into w) where the features
    differ least and that lower bound of the pose error (per joint max(|height diff|, |reach
    diff|) <= its distance).  Each pair's sums are those of the pair alone, to the bit: the
    reductions run over the same trailing axes of the same contiguous rows."""
    fa = np.stack([a.feat[:, :-1] for a, _ in pairs])
    fb = np.stack([b.feat[:, :-1] for _, b in pairs])
    half = fa.shape[2] // 2
    d = np.abs(fa[:, None] - fb[:, w.at])
    bound = (w.okf * np.maximum(d[..., :half], d[..., half:])).sum(axis=(2, 3)) / (w.frames * joints)
    k = np.argmin(bound, axis=1)
    return k, bound[np.arange(len(k)), k]


def _fit_best(a: ClipArrays, b: ClipArrays, w: Versions) -> tuple[float, float, float]:
    """(pose, root, offset) of the version of b (in w) that _fit best fits onto a, against the
    tolerances."""
    v = b.table[w.at]
    pose, root = _fit(a.jp, a.root, v[..., :-3].reshape(v.shape[:2] + (-1, 3)), v[..., -3:], w.ok)
    k = int(np.argmin(np.maximum(pose / POSE_TOL_M, root / ROOT_TOL_M)))
    return float(pose[k]), float(root[k]), float(w.offsets[k])


def _prune(pairs: list[tuple[ClipArrays, ClipArrays]], w: Versions, joints: int) -> tuple[np.ndarray, np.ndarray]:
    """Lower bounds of what _fit gives each version in w (quarter frames, the same for all these
    pairs), per pair: (pose bound (P, K), root bound (P, K)).  The same bound as _screen's at each
    version's own frames, and the root's height difference: _fit's turn about the vertical keeps
    heights and horizontal distances, so |height diff| and |reach diff| are each at most a joint's
    distance (the triangle inequality), and the hips (relative 0) add 0 to the mean over the J
    joints; the root's shift has no vertical part, so its distance is at least |height diff|.
    Each pair's sums are its own alone, to the bit, as in _screen."""
    fa = np.stack([a.feat for a, _ in pairs])
    fq = np.stack([b.quarter for _, b in pairs])
    half = (fa.shape[2] - 1) // 2
    d = np.abs(fa[:, None] - fq[:, w.at])
    d[:, ~w.ok] = 0.0
    pose_lb = np.maximum(d[..., :half], d[..., half:-1]).sum(axis=(2, 3)) / (w.frames * joints)
    root_lb = d[..., -1].sum(axis=2) / w.frames
    return pose_lb, root_lb


def _whole(na: int, nb: int, versions: Callable[[int, int, tuple[float, ...]], Versions]) -> Versions:
    """The whole-frame versions of an nb-frame clip against an na-frame one (up to max_shift)."""
    shift = max_shift(max(na, nb))
    return versions(na, nb, tuple(float(o) for o in range(-shift, shift + 1)))


def check(
    pairs: list[tuple[ClipArrays, ClipArrays, float]],
    prune: bool = False,
    versions: Callable[[int, int, tuple[float, ...]], Versions] = versions_of,
) -> list[tuple[float, float, float]]:
    """The check of errors() for pairs (a, b, pose tolerance) whose clips have the same two lengths, a step at
    a time over all of them (numpy calls on many small pairs at once): _screen picks each pair's
    whole-frame offset, and a pair whose bound there is over BOUND_MARGIN x its tolerance keeps
    it as its pose error, with an infinite root error (sub-frame offsets can lower it, not by
    this much).  The rest are fitted at that offset and the quarter frames within half a frame of
    it (_fit_best).  With prune, a pair that cannot pass (pose under its tolerance and root
    under ROOT_TOL_M) is given up before the fit, with an infinite root error: find() keeps a
    pair only if the version chosen passes both, so one with every version's bound (_prune) over
    a tolerance is never kept.  PRUNE_EPS_M covers the rounding (of order 1e-15 m here) between
    those sums and _fit's."""
    a0, b0, _ = pairs[0]
    na, nb, joints = len(a0.jp), len(b0.jp), a0.jp.shape[1]
    w = _whole(na, nb, versions)
    if not len(w.offsets):
        return [(math.inf, math.inf, 0.0)] * len(pairs)
    ks, bounds = _screen([(a, b) for a, b, _ in pairs], w, joints)
    out: list[tuple[float, float, float]] = [
        (float(bound), math.inf, float(w.offsets[k])) for k, bound in zip(ks, bounds)
    ]
    near: dict[float, list[int]] = {}  # the pairs to fit, by the whole-frame offset chosen
    for i, ((_, _, tol), bound) in enumerate(zip(pairs, bounds)):
        if bound <= BOUND_MARGIN * tol:
            near.setdefault(out[i][2], []).append(i)
    for offset, at in near.items():
        wq = versions(na, nb, tuple(offset + np.array((0.0,) + SUBFRAME)))
        if prune:
            pose_lb, root_lb = _prune([pairs[i][:2] for i in at], wq, joints)
            gone = np.all(
                (pose_lb > np.array([pairs[i][2] for i in at])[:, None] + PRUNE_EPS_M)
                | (root_lb > ROOT_TOL_M + PRUNE_EPS_M),
                axis=1,
            )
        for j, i in enumerate(at):
            if prune and gone[j]:
                out[i] = (float(pose_lb[j].min()), math.inf, float(wq.offsets[0]))
            else:
                out[i] = _fit_best(pairs[i][0], pairs[i][1], wq)
    return out


def errors(
    a_jp: np.ndarray, a_root: np.ndarray, b_jp: np.ndarray, b_root: np.ndarray, pose_tol: float = POSE_TOL_M
) -> tuple[float, float, float]:
    """(mean hips-relative joint distance, mean root distance, offset) in metres and frames of b's
    frames against a's, frame i of a being b at i + offset: at the whole-frame offset (up to
    max_shift) where the heading-free features differ least (a lower bound of the pose error),
    and the quarter frames within half a frame of it: the one best against the tolerances."""
    return check([(ClipArrays.of(a_jp, a_root), ClipArrays.of(b_jp, b_root), pose_tol)])[0]
