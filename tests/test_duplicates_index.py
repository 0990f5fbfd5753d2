"""The near-duplicate search's candidate index (pipeline.duplicates._candidates: a cKDTree per
bucket of lengths, pairs within a bucket and with the next one) lists exactly the pairs one
radius search over all fingerprints and the length rule give, across bucket boundaries, and the
pruning of pair_check never gives up a pair the full check accepts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from animgan.pipeline import duplicates, pair_check
from tests.test_duplicates import _motion, _turned

RADIUS = duplicates.KEY_RMS_M * math.sqrt(102)


def _prints(keys: np.ndarray, n_frames: list[int], sources: list[str] | None = None) -> list[duplicates.Print]:
    sources = sources or [f"s{i}" for i in range(len(keys))]
    return [duplicates.Print(i, sources[i], n, keys[i].astype(np.float32)) for i, n in enumerate(n_frames)]


def _brute(prints: list[duplicates.Print]) -> set[tuple[int, int]]:
    """Every pair within the radius (the float64 keys, as _candidates), of other inputs, lengths close."""
    keys = np.stack([p.key for p in prints]).astype(np.float64)
    out = set()
    for i in range(len(prints)):
        for j in range(i + 1, len(prints)):
            a, b = prints[i], prints[j]
            close = abs(a.n_frames - b.n_frames) <= pair_check.max_shift(max(a.n_frames, b.n_frames))
            if close and a.source != b.source and np.linalg.norm(keys[i] - keys[j]) <= RADIUS:
                out.add((i, j))
    return out


def test_length_buckets_hold_every_pair_the_length_rule_keeps_in_one_or_two_neighbours():
    n = np.arange(1, 2001)
    bucket = duplicates.length_buckets(n)
    assert np.all(np.diff(bucket) >= 0) and bucket.max() < 100  # few buckets, in order of length
    for na in n:
        nb = n[(n >= na) & (n - na <= np.maximum(1, np.round(pair_check.SHIFT_FRACTION * n)))]
        assert np.all(duplicates.length_buckets(nb) - duplicates.length_buckets(np.array([na]))[0] <= 1)


def test_a_pair_straddling_a_bucket_boundary_is_found_just_inside_the_radius_not_just_outside():
    bucket = duplicates.length_buckets(np.arange(1, 400))
    edge = int(np.nonzero(np.diff(bucket))[0][-1]) + 2  # the first length of the last bucket
    na, nb = edge - 1, edge  # one frame apart: the length rule keeps them, the buckets differ
    assert duplicates.length_buckets(np.array([na]))[0] + 1 == duplicates.length_buckets(np.array([nb]))[0]
    rng = np.random.default_rng(3)
    base = rng.normal(0, 1, 102)
    step = rng.normal(0, 1, 102)
    step /= np.linalg.norm(step)
    inside, outside = base + step * RADIUS * (1 - 1e-4), base + step * RADIUS * (1 + 1e-4)
    keys = np.stack([base, inside, outside]).astype(np.float32)
    prints = _prints(keys, [na, nb, nb], ["s0", "s1", "s1"])  # 1 and 2: one input, never paired
    assert duplicates._candidates(prints).tolist() == [[0, 1]]
    # the same across three buckets' worth of lengths: the length rule, not the buckets, decides
    far = _prints(np.stack([base, base, base]).astype(np.float32), [na, nb, 2 * nb])
    assert duplicates._candidates(far).tolist() == [[0, 1]]


@pytest.mark.parametrize("seed", range(4))
def test_the_index_lists_what_one_radius_search_and_the_length_rule_list(seed):
    """Clustered fingerprints (many within the radius of each other) over lengths 2-320, with
    some clips of one input: the same pairs, in the same order, as the brute force."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 0.3, (6, 102))
    keys = centres[rng.integers(0, 6, 400)] + rng.normal(0, 0.025, (400, 102))
    n_frames = [int(v) for v in np.exp(rng.uniform(np.log(2), np.log(320), 400))]
    sources = [f"s{i // 3 if i % 7 == 0 else i}" for i in range(400)]
    prints = _prints(keys, n_frames, sources)
    got = duplicates._candidates(prints)
    want = sorted(_brute(prints))
    assert [tuple(p) for p in got.tolist()] == want and len(want) > 200
    assert duplicates.jobs(prints) == [(a, b, pair_check.POSE_TOL_M) for a, b in want]


def test_pruning_never_gives_up_a_pair_the_full_check_accepts():
    """Random near-copies (turned, shifted, noisy across the tolerances, trimmed, the root path
    bent): check with its lower-bound pruning passes exactly the pairs it passes without (every
    pair fitted)."""
    rng = np.random.default_rng(5)
    pairs = []
    for _ in range(40):
        n = int(rng.integers(8, 40))
        jp, root = _motion(rng, n + 1)
        tj, tr = _turned(jp, root, float(rng.uniform(-3, 3)), rng.normal(0, 1, 3) * [1, 0, 1])
        tj = tj + rng.normal(0, float(rng.choice([0.0, 0.01, 0.02, 0.03, 0.05])), tj.shape).astype(np.float32)
        tr = tr + np.cumsum(rng.normal(0, float(rng.choice([0.0, 0.02, 0.05])), tr.shape), axis=0).astype(np.float32)
        cut = int(rng.integers(0, 2))
        a = pair_check.ClipArrays.of(jp[:n], root[:n])
        b = pair_check.ClipArrays.of(tj[cut : cut + n], tr[cut : cut + n])
        pairs.append((a, b, float(rng.choice([pair_check.POSE_TOL_M, pair_check.CROSS_POSE_TOL_M]))))
    groups: dict[tuple[int, int], list] = {}
    for p in pairs:
        groups.setdefault((len(p[0].jp), len(p[1].jp)), []).append(p)

    def passed(prune: bool) -> list[bool]:
        out = []
        for group in groups.values():
            out += [
                pose < tol and root < pair_check.ROOT_TOL_M
                for (_, _, tol), (pose, root, _) in zip(group, pair_check.check(group, prune=prune))
            ]
        return out

    assert passed(True) == passed(False) and 5 < sum(passed(False)) < len(pairs)
