"""Near-identical canonical clips from different inputs: one take arriving twice (CMU as BVH and
inside another collection, one motion exported in two formats, a re-export with other channels,
a copy trimmed by a few frames).

Byte-identical inputs are caught by their hashes in the build; these are not byte-identical, so
they are found on the canonical clips themselves.  A clip's fingerprint is the mean and spread
over its frames of heading-free features (each joint's height above the hips and horizontal
distance from them, the hips' height) and the joints' mean speed about the hips: it does not
depend on the clip's first-frame normalisation and hardly on a frame more or less, so a radius
search over the fingerprints finds the candidates among clips whose lengths differ by at most
max_shift frames: a cKDTree per bucket of lengths (length_buckets), searched within itself and
against the next bucket's, so the index costs O(n log n) and lists only pairs the length rule can
keep (O(k) more for k candidates).  k itself is the data's: every pair of takes of one gesture
within the radius is one, so a corpus with more takes of the same gestures has quadratically
more (see benchmarks/bench_scale.py).  Each candidate pair is verified frame by frame: at the whole-frame
start offset (up to max_shift) where the features differ least, and at quarter frames within
half a frame of it (the other clip interpolated, Catmull-Rom: a trimmed copy's 5 fps frames fall
between the original's), after the turn about the vertical and the horizontal shift that best
fit one clip onto the other over the frames they share (each clip is normalised at its own first
frame, so a copy that starts later is turned and shifted): mean hips-relative joint distance
under POSE_TOL_M and mean root distance under ROOT_TOL_M (a pair whose lower bounds of these,
from the features, are already over them is not fitted: see pair_check.check).  A clip pairs
with at most one clip of each other input, its closest (ties kept), so a long take's pieces are
not linked crosswise.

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

from animgan.pipeline.pair_check import (
    CROSS_POSE_TOL_M,
    POSE_TOL_M,
    ROOT_TOL_M,
    SHIFT_FRACTION,
    ClipArrays,
    Versions,
    check,
    features,
    max_shift,
    versions_of,
)

# candidate radius: RMS difference per fingerprint value.  Measured over the 1,341 pairs verified
# on the sample corpus, the re-exports of tests/test_duplicates_corpora.py and Bandai-Namco set 2:
# median 0.5 cm, 99th percentile 1.8 cm, at most 2.2 cm (the fingerprint of a trimmed short clip
# moves with the frames it lost).  4 cm keeps them all and fits 2.5x fewer candidates than 10 cm.
KEY_RMS_M = 0.04
TIE_M = 1e-6
# find() keeps each clip's prepared arrays (ClipArrays: about 4.2 kB a frame) and the frames each start
# offset pairs (Versions: decided by the two lengths) while these many bytes allow, least recently
# used out first.  The 867 clips of the 877 shared BVH files take 109 MB; with 64 MB, 4% are reread.
CLIP_CACHE_BYTES = 128 << 20
VERSION_CACHE_BYTES = 32 << 20
SCREEN_BYTES = 16 << 20  # a batch's first-step differences at most (pair_check._screen)


@dataclass
class Print:
    """One clip's fingerprint and where to reread it."""

    row: int  # index in the build's row order
    source: str  # the input's content hash: clips of one input are never duplicates
    n_frames: int
    key: np.ndarray  # fingerprint(): (5 * joints - 3,) float32 (102 for 21 joints)
    collection: str = ""  # adapter and data set: sets the pose tolerance (see find)
    clip_key: str = ""  # pair_cache.clip_key of its frames ("": none, its pairs are always checked)


def fingerprint(joint_positions: np.ndarray, root: np.ndarray) -> np.ndarray:
    """(n, 63) joint positions and (n, 3) root -> the clip's fingerprint: the mean and spread of
    its heading-free features over its frames, and the joints' mean speed about the hips."""
    f = features(joint_positions, root)
    jp = np.asarray(joint_positions, np.float64).reshape(len(joint_positions), -1, 3)
    rel = jp[:, 1:] - jp[:, :1]
    speed = np.linalg.norm(np.diff(rel, axis=0), axis=-1).mean(axis=0) if len(rel) > 1 else np.zeros(rel.shape[1])
    return np.concatenate([f.mean(axis=0), f.std(axis=0), speed]).astype(np.float32)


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


def length_buckets(n_frames: np.ndarray) -> np.ndarray:
    """Each clip's bucket of lengths, numbered from 0: a pair whose lengths differ by at most
    max_shift of the longer (the only pairs check can fit) lies in one bucket or two neighbours.
    Bucket k is the lengths [e_k, e_k+1), e_k+1 the first length e over e_k with e - e_k >=
    max_shift(e): for na < e_k+1 <= e_k+2 <= nb, nb - max_shift(nb) never falls as nb grows (the
    shift grows by at most a frame a frame), so it is at least e_k+2 - max_shift(e_k+2) >= e_k+1 > na."""
    n = np.asarray(n_frames, int)
    edges = [0]
    while edges[-1] <= n.max(initial=0):
        e = edges[-1] + 1
        while e - edges[-1] < max_shift(e):
            e += 1
        edges.append(e)
    return np.searchsorted(np.array(edges), n, side="right") - 1


def _near(keys: np.ndarray, bucket: np.ndarray, radius: float) -> np.ndarray:
    """(k, 2) index pairs i < j with keys within `radius` (Euclidean, ends included) and buckets
    equal or neighbours: a cKDTree per bucket, its pairs, and those with the next bucket's tree.
    Only pairs that may pass the length rule are ever listed, so the work and memory follow the
    candidates (and n log n for the trees), not every pair of alike fingerprints."""
    from scipy.spatial import cKDTree

    members = {b: np.nonzero(bucket == b)[0] for b in np.unique(bucket)}
    trees = {b: cKDTree(keys[rows]) for b, rows in members.items()}
    found = []
    for b, rows in members.items():
        found.append(rows[trees[b].query_pairs(radius, output_type="ndarray").reshape(-1, 2)])
        if b + 1 in trees:
            m = trees[b].sparse_distance_matrix(trees[b + 1], radius, output_type="ndarray")
            found.append(np.stack([rows[m["i"]], members[b + 1][m["j"]]], axis=1))
    pairs = np.concatenate(found).astype(int) if found else np.zeros((0, 2), int)
    return np.sort(pairs, axis=1)


def _candidates(prints: list[Print]) -> np.ndarray:
    """(k, 2) index pairs into prints: fingerprints within the radius, other inputs, lengths close;
    sorted.  The index (_near over length_buckets) lists each pair the rule keeps: O(n log n + k)."""
    if len(prints) < 2:
        return np.zeros((0, 2), int)
    keys = np.stack([p.key for p in prints]).astype(np.float64)
    n = np.array([p.n_frames for p in prints])
    pairs = _near(keys, length_buckets(n), KEY_RMS_M * math.sqrt(keys.shape[1]))
    if not len(pairs):
        return np.zeros((0, 2), int)
    src = np.array([p.source for p in prints], dtype=object)
    longer = np.maximum(n[pairs[:, 0]], n[pairs[:, 1]])
    slack = np.maximum(1, np.round(SHIFT_FRACTION * longer))
    keep = (np.abs(n[pairs[:, 0]] - n[pairs[:, 1]]) <= slack) & (src[pairs[:, 0]] != src[pairs[:, 1]])
    pairs = pairs[keep]
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


Job = tuple[int, int, float]  # (row a, row b, pose tolerance): a candidate pair to verify, a < b
Answer = tuple[float, float, float]  # (pose_m, root_m, offset) of a checked pair (pair_check.check)
Found = tuple[int, int, float, float, float]  # (row a, row b, pose_m, root_m, offset) of a pair that passed


def jobs(prints: list[Print]) -> list[Job]:
    """The candidate pairs to verify, in a fixed order (by row a, then b), with their tolerance."""
    at = _candidates(prints)
    row = np.array([p.row for p in prints], int)
    coll = np.array([p.collection for p in prints], dtype=object)
    a, b = row[at[:, 0]], row[at[:, 1]]
    tol = np.where(coll[at[:, 0]] == coll[at[:, 1]], POSE_TOL_M, CROSS_POSE_TOL_M)
    return list(zip(np.minimum(a, b).tolist(), np.maximum(a, b).tolist(), tol.tolist()))


def check_all(todo: list[Job], load: Callable[[int], tuple[np.ndarray, np.ndarray]]) -> list[Answer]:
    """Every job's answer (pair_check.check), in `todo`'s order; `load(row) -> (joint_positions,
    root)`.  Each pair's answer depends on its two clips alone, so any split of the jobs
    (pipeline.row_plan runs pieces in the build's workers, and keeps answers between builds:
    pipeline.pair_cache) gives the same answers."""
    clips, sets = _Lru(CLIP_CACHE_BYTES), _Lru(VERSION_CACHE_BYTES)

    def clip(row: int) -> ClipArrays:
        return clips.get(row, lambda: ClipArrays.of(*load(row)))

    def versions(na: int, nb: int, offsets: tuple[float, ...]) -> Versions:
        return sets.get((na, nb, offsets), lambda: versions_of(na, nb, offsets))

    # the jobs by the two clips' lengths, a batch of them checked at once (check: one numpy
    # call for many small pairs), the answers put back in todo's order
    groups: dict[tuple[int, int], list[int]] = {}
    for k, (a, b, _) in enumerate(todo):
        groups.setdefault((len(clip(a).jp), len(clip(b).jp)), []).append(k)
    answers: list[Answer] = [(math.inf, math.inf, 0.0)] * len(todo)
    for (na, nb), ks in groups.items():
        # _screen's (pairs, offsets, frames, features) float64 differences within SCREEN_BYTES
        per_pair = 8 * (2 * max_shift(max(na, nb)) + 1) * na * clip(todo[ks[0]][0]).feat.shape[1]
        step = max(1, SCREEN_BYTES // per_pair)
        for start in range(0, len(ks), step):
            batch = ks[start : start + step]
            pairs = [(clip(todo[k][0]), clip(todo[k][1]), todo[k][2]) for k in batch]
            for k, got in zip(batch, check(pairs, prune=True, versions=versions)):
                answers[k] = got
    return answers


def passing(todo: list[Job], answers: list[Answer]) -> list[Found]:
    """The jobs whose answers pass: pose under their tolerance, root under ROOT_TOL_M."""
    return [
        (a, b, pose, root, offset)
        for (a, b, tol), (pose, root, offset) in zip(todo, answers)
        if pose < tol and root < ROOT_TOL_M
    ]


def verify(todo: list[Job], load: Callable[[int], tuple[np.ndarray, np.ndarray]]) -> list[Found]:
    """The pairs of `todo` that pass the frame-by-frame check, in `todo`'s order."""
    return passing(todo, check_all(todo, load))


def find(
    prints: list[Print],
    load: Callable[[int], tuple[np.ndarray, np.ndarray]],
    run: Callable[[list[Job]], list[Answer]] | None = None,
) -> list[dict]:
    """Verified near-duplicate pairs {"a", "b", "pose_m", "root_m", "offset"} (a < b in row order),
    from the fingerprints and `load(row) -> (joint_positions, root)` for the frame-by-frame check
    (`run(jobs)`: check_all elsewhere, the same answers in the same order; None: here)."""
    todo = jobs(prints)
    return pairs_of(prints, passing(todo, check_all(todo, load) if run is None else run(todo)))


def pairs_of(prints: list[Print], found: list[Found]) -> list[dict]:
    """find()'s pairs from the jobs that passed: a clip pairs with its closest clip of each other
    input (ties kept)."""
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
