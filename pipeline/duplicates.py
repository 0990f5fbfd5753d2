"""Near-identical canonical clips from different inputs: one take arriving twice (CMU as BVH and
inside another collection, one motion exported in two formats, a re-export with other channels,
a copy trimmed by a few frames).

Byte-identical inputs are caught by their hashes in the build; these are not byte-identical, so
they are found on the canonical clips themselves.  A clip's fingerprint is the mean and spread
over its frames of heading-free features (each joint's height above the hips and horizontal
distance from them, the hips' height) and the joints' mean speed about the hips: it does not
depend on the clip's first-frame normalisation and hardly on a frame more or less, so a radius
search (cKDTree) over all fingerprints finds the candidates among clips whose lengths differ by
at most max_shift frames.  Each candidate pair is verified frame by frame: at the whole-frame
start offset (up to max_shift) where the features differ least, and at quarter frames within
half a frame of it (the other clip interpolated, Catmull-Rom: a trimmed copy's 5 fps frames fall
between the original's), after the turn about the vertical and the horizontal shift that best
fit one clip onto the other over the frames they share (each clip is normalised at its own first
frame, so a copy that starts later is turned and shifted): mean hips-relative joint distance
under POSE_TOL_M and mean root distance under ROOT_TOL_M (a pair whose lower bounds of these,
from the features, are already over them is not fitted: see _verify).  A clip pairs with at most
one clip of each other input, its closest (ties kept), so a long take's pieces are not linked
crosswise.

Tolerances.  Within one collection (same adapter and data set) POSE_TOL_M = 3 cm: two
performances of one actor can come close (Xia's proud and neutral takes of content clip 22:
4.8 cm; Bandai-Namco's bow_giant and bow_chimpira 4.1 cm, bye_sad and byebye_sad 5.0 cm), and
repeated takes of one simple gesture are as close as a re-export (Bandai-Namco set 2,
raise-up-left-hand_normal_004 and _005: 0.5 cm), so such pairs are linked for the splits but both
kept (pipeline.row_plan.plan_rows).  Across collections CROSS_POSE_TOL_M = 5 cm: the same take read
through another format's point set (Kinect joints, MMM markers) retargets a few cm apart.

Measured at 5 fps after the fit: the same motion in the sample corpus's formats and rigs differs
by 0.0-2.9 cm in pose (its Kinect copies the most) and 0.0-6.8 cm at the root; real BVH takes
(Xia, Bandai-Namco, CMU) re-saved with other number formats, cut by one source frame, half a 5 fps
frame or a whole one at the start, or by a 5 fps frame at the end, by 0.0-2.0 cm in pose and
0.0-3.0 cm at the root.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

import numpy as np

POSE_TOL_M = 0.03  # within one collection (same adapter and data set)
CROSS_POSE_TOL_M = 0.05  # across collections: another format's point set retargets a few cm apart
ROOT_TOL_M = 0.10
SHIFT_FRACTION = 0.1  # start offsets and length differences up to 10% of a clip (at least a frame)
SUBFRAME = (-0.5, -0.25, 0.25, 0.5)  # quarter frames either side of the best whole-frame offset
# candidate radius: RMS difference per fingerprint value.  Measured over the 1,341 pairs verified
# on the sample corpus, the re-exports of tests/test_duplicates_corpora.py and Bandai-Namco set 2:
# median 0.5 cm, 99th percentile 1.8 cm, at most 2.2 cm (the fingerprint of a trimmed short clip
# moves with the frames it lost).  4 cm keeps them all and fits 2.5x fewer candidates than 10 cm.
KEY_RMS_M = 0.04
TIE_M = 1e-6
# A pair whose whole-frame feature bound is over this many pose tolerances is not fitted.  The
# bound is a lower bound of the pose error at whole-frame offsets only: a quarter-frame shift can
# bring a trimmed copy well below it.  Measured over the 619 pairs verified on the sample corpus
# and the re-exports of tests/test_duplicates_corpora.py: bound at most 3.7 cm (pose 1.5 cm), so
# 2x (6 cm within a collection, 10 cm across) keeps them all.  Against the earlier fixed 9 cm, a
# no-op rebuild of Bandai-Namco set 2 (630 clips, all one collection) took 15 s instead of 29 s,
# with the same 373 pairs found.
BOUND_MARGIN = 2.0
PRUNE_EPS_M = 1e-9  # slack on the lower bounds find() gives pairs up with (see _verify): far over rounding
# find() keeps each clip's prepared arrays (_Clip: about 4.2 kB a frame) and the frames each start
# offset pairs (_Versions: decided by the two lengths) while these many bytes allow, least recently
# used out first.  The 867 clips of the 877 shared BVH files take 109 MB; with 64 MB, 4% are reread.
CLIP_CACHE_BYTES = 128 << 20
VERSION_CACHE_BYTES = 32 << 20


@dataclass
class Print:
    """One clip's fingerprint and where to reread it."""

    row: int  # index in the build's row order
    source: str  # the input's content hash: clips of one input are never duplicates
    n_frames: int
    key: np.ndarray  # fingerprint(): (5 * joints - 3,) float32 (102 for 21 joints)
    collection: str = ""  # adapter and data set: sets the pose tolerance (see find)


def _features(joint_positions: np.ndarray, root: np.ndarray) -> np.ndarray:
    """(n, 3 J) joint positions, (n, 3) root -> (n, 2 (J - 1) + 1) heading-free features."""
    jp = np.asarray(joint_positions, np.float64).reshape(len(joint_positions), -1, 3)
    rel = jp[:, 1:] - jp[:, :1]
    return np.concatenate(
        [rel[..., 1], np.hypot(rel[..., 0], rel[..., 2]), np.asarray(root, np.float64)[:, 1:2]], axis=1
    )


def fingerprint(joint_positions: np.ndarray, root: np.ndarray) -> np.ndarray:
    """(n, 63) joint positions and (n, 3) root -> the clip's fingerprint: the mean and spread of
    its heading-free features over its frames, and the joints' mean speed about the hips."""
    f = _features(joint_positions, root)
    jp = np.asarray(joint_positions, np.float64).reshape(len(joint_positions), -1, 3)
    rel = jp[:, 1:] - jp[:, :1]
    speed = np.linalg.norm(np.diff(rel, axis=0), axis=-1).mean(axis=0) if len(rel) > 1 else np.zeros(rel.shape[1])
    return np.concatenate([f.mean(axis=0), f.std(axis=0), speed]).astype(np.float32)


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
class _Clip:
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
    def of(cls, joint_positions: np.ndarray, root: np.ndarray) -> _Clip:
        jp = np.asarray(joint_positions, np.float64).reshape(len(joint_positions), -1, 3)
        r = np.asarray(root, np.float64)
        n = len(jp)
        # _between works element by element: its rows at these times are, to the bit, what it
        # gives for any times on the quarter grid
        table = _between(np.concatenate([jp.reshape(n, -1), r], axis=1), np.arange(4 * max(n - 1, 0) + 1) / 4)
        return cls(jp, r, _features(jp, r), table, _features(table[:, :-3], table[:, -3:]))

    @property
    def nbytes(self) -> int:
        return sum(x.nbytes for x in (self.jp, self.root, self.feat, self.table, self.quarter))


@dataclass(frozen=True)
class _Versions:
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


def _versions(na: int, nb: int, offsets: tuple[float, ...]) -> _Versions:
    shift = max_shift(max(na, nb))
    need = max(2, max(na, nb) - shift - 1)
    t = np.arange(na)[None, :] + np.array(offsets)[:, None]
    ok = (t >= -1e-9) & (t <= nb - 1 + 1e-9)
    use = ok.sum(axis=1) >= need
    t, ok = np.clip(t[use], 0, nb - 1), ok[use]
    at = t.round() if all(o == round(o) for o in offsets) else np.rint(4 * t)  # t: on the quarter grid
    v = _Versions(ok, ok.astype(np.float64)[..., None], np.array(offsets)[use], ok.sum(axis=1), at.astype(int))
    for x in (v.ok, v.okf, v.offsets, v.frames, v.at):
        x.flags.writeable = False
    return v


class _Lru:
    """Values (with an nbytes) by key, at most `limit` bytes of them (and the last one), least
    recently used out first."""

    def __init__(self, limit: int) -> None:
        self.limit, self.held, self.items = limit, 0, OrderedDict[Hashable, Any]()

    def get(self, key: Hashable, make: Callable[[], Any]) -> Any:
        if key in self.items:
            self.items.move_to_end(key)
            return self.items[key]
        value = self.items[key] = make()
        self.held += value.nbytes
        while self.held > self.limit and len(self.items) > 1:
            self.held -= self.items.popitem(last=False)[1].nbytes
        return value


def _verify(
    a: _Clip,
    b: _Clip,
    pose_tol: float,
    prune: bool = False,
    versions: Callable[[int, int, tuple[float, ...]], _Versions] = _versions,
) -> tuple[float, float, float]:
    """errors() on prepared clips, `versions` giving _versions (or a cache of them).  With prune,
    a pair that cannot pass (pose under pose_tol and root under ROOT_TOL_M) may be given up
    before the fit, with an infinite root error."""
    na, nb, joints = len(a.jp), len(b.jp), a.jp.shape[1]
    shift = max_shift(max(na, nb))
    # whole frames, on the features: per joint max(|height diff|, |reach diff|) <= its distance
    w = versions(na, nb, tuple(float(o) for o in range(-shift, shift + 1)))
    if not len(w.offsets):
        return math.inf, math.inf, 0.0
    fa, fb = a.feat[:, :-1], b.feat[:, :-1]
    half = fa.shape[1] // 2
    d = np.abs(fa[None] - fb[w.at])
    bound = (w.okf * np.maximum(d[..., :half], d[..., half:])).sum(axis=(1, 2)) / (w.frames * joints)
    k = int(np.argmin(bound))
    if bound[k] > BOUND_MARGIN * pose_tol:  # sub-frame offsets can lower it, not by this much
        return float(bound[k]), math.inf, float(w.offsets[k])
    w = versions(na, nb, tuple(float(w.offsets[k]) + np.array((0.0,) + SUBFRAME)))
    if prune:
        # The same bound at each version's own (quarter) frames, and the root's height difference,
        # are lower bounds of what _fit gives that version: its turn about the vertical keeps
        # heights and horizontal distances, so |height diff| and |reach diff| are each at most a
        # joint's distance (the triangle inequality), and the hips (relative 0) add 0 to the mean
        # over the J joints; the root's shift has no vertical part, so its distance is at least
        # |height diff|.  find() keeps a pair only if the version chosen has pose < pose_tol and
        # root < ROOT_TOL_M, so one with every version's bound over a tolerance is never kept.
        # PRUNE_EPS_M covers the rounding (of order 1e-15 m here) between these sums and _fit's.
        d = np.abs(a.feat[None] - b.quarter[w.at])
        d[~w.ok] = 0.0
        pose_lb = np.maximum(d[..., :half], d[..., half:-1]).sum(axis=(1, 2)) / (w.frames * joints)
        root_lb = d[..., -1].sum(axis=1) / w.frames
        if np.all((pose_lb > pose_tol + PRUNE_EPS_M) | (root_lb > ROOT_TOL_M + PRUNE_EPS_M)):
            return float(pose_lb.min()), math.inf, float(w.offsets[0])
    v = b.table[w.at]
    pose, root = _fit(a.jp, a.root, v[..., :-3].reshape(v.shape[:2] + (-1, 3)), v[..., -3:], w.ok)
    k = int(np.argmin(np.maximum(pose / POSE_TOL_M, root / ROOT_TOL_M)))
    return float(pose[k]), float(root[k]), float(w.offsets[k])


def errors(
    a_jp: np.ndarray, a_root: np.ndarray, b_jp: np.ndarray, b_root: np.ndarray, pose_tol: float = POSE_TOL_M
) -> tuple[float, float, float]:
    """(mean hips-relative joint distance, mean root distance, offset) in metres and frames of b's
    frames against a's, frame i of a being b at i + offset: at the whole-frame offset (up to
    max_shift) where the heading-free features differ least (a lower bound of the pose error),
    and the quarter frames within half a frame of it: the one best against the tolerances."""
    return _verify(_Clip.of(a_jp, a_root), _Clip.of(b_jp, b_root), pose_tol)


def _candidates(prints: list[Print]) -> np.ndarray:
    """(k, 2) index pairs into prints: fingerprints within the radius, other inputs, lengths close."""
    from scipy.spatial import cKDTree

    if len(prints) < 2:
        return np.zeros((0, 2), int)
    keys = np.stack([p.key for p in prints]).astype(np.float64)
    pairs = cKDTree(keys).query_pairs(KEY_RMS_M * math.sqrt(keys.shape[1]), output_type="ndarray")
    if not len(pairs):
        return np.zeros((0, 2), int)
    n = np.array([p.n_frames for p in prints])
    src = np.array([p.source for p in prints], dtype=object)
    longer = np.maximum(n[pairs[:, 0]], n[pairs[:, 1]])
    slack = np.maximum(1, np.round(SHIFT_FRACTION * longer))
    keep = (np.abs(n[pairs[:, 0]] - n[pairs[:, 1]]) <= slack) & (src[pairs[:, 0]] != src[pairs[:, 1]])
    pairs = pairs[keep]
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


Job = tuple[int, int, float]  # (row a, row b, pose tolerance): a candidate pair to verify, a < b
Found = tuple[int, int, float, float, float]  # (row a, row b, pose_m, root_m, offset) of a pair that passed


def jobs(prints: list[Print]) -> list[Job]:
    """The candidate pairs to verify, in a fixed order (by row a, then b), with their tolerance."""
    out = []
    for i, j in _candidates(prints):
        a, b = prints[i], prints[j]
        if a.row > b.row:
            a, b = b, a
        out.append((a.row, b.row, POSE_TOL_M if a.collection == b.collection else CROSS_POSE_TOL_M))
    return out


def verify(todo: list[Job], load: Callable[[int], tuple[np.ndarray, np.ndarray]]) -> list[Found]:
    """The pairs of `todo` that pass the frame-by-frame check, in `todo`'s order; `load(row) ->
    (joint_positions, root)`.  Each pair's answer depends on its two clips alone, so any split
    of the jobs (pipeline.row_plan runs pieces in the build's workers) finds the same pairs."""
    clips, sets = _Lru(CLIP_CACHE_BYTES), _Lru(VERSION_CACHE_BYTES)

    def clip(row: int) -> _Clip:
        return clips.get(row, lambda: _Clip.of(*load(row)))

    def versions(na: int, nb: int, offsets: tuple[float, ...]) -> _Versions:
        return sets.get((na, nb, offsets), lambda: _versions(na, nb, offsets))

    found = []
    for a, b, tol in todo:
        pose, root, offset = _verify(clip(a), clip(b), tol, prune=True, versions=versions)
        if pose < tol and root < ROOT_TOL_M:
            found.append((a, b, pose, root, offset))
    return found


def find(
    prints: list[Print],
    load: Callable[[int], tuple[np.ndarray, np.ndarray]],
    run: Callable[[list[Job]], list[Found]] | None = None,
) -> list[dict]:
    """Verified near-duplicate pairs {"a", "b", "pose_m", "root_m", "offset"} (a < b in row order),
    from the fingerprints and `load(row) -> (joint_positions, root)` for the frame-by-frame check
    (`run(jobs)`: verify() elsewhere, the same pairs in the same order; None: here)."""
    todo = jobs(prints)
    found = verify(todo, load) if run is None else run(todo)
    # a clip pairs with its closest clip of each other input (ties kept)
    source = {p.row: p.source for p in prints}
    closest: dict[tuple[int, str], float] = {}
    for a, b, pose, _, _ in found:
        for k in ((a, source[b]), (b, source[a])):
            closest[k] = min(closest.get(k, math.inf), pose)
    pairs = [
        {"a": a, "b": b, "pose_m": round(pose, 4), "root_m": round(root, 4), "offset": offset}
        for a, b, pose, root, offset in found
        if pose <= closest[(a, source[b])] + TIE_M and pose <= closest[(b, source[a])] + TIE_M
    ]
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
