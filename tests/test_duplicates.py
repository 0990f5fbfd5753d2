"""The near-duplicate search's shortcuts (pipeline.duplicates.find) change nothing it finds: the
per-clip quarter-frame table is the interpolation to the bit, and the pairs given up before the
fit by their lower bounds are pairs the full check rejects."""

from __future__ import annotations

import math

import numpy as np
import pytest

from animgan.pipeline import duplicates, pair_check

J = 21


def _motion(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 63) joint positions and (n, 3) root of a smooth made-up motion, hips at the root."""
    rest = rng.normal(0, 0.3, (1, J, 3))
    sway = np.cumsum(rng.normal(0, 0.04, (n, J, 3)), axis=0)
    root = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0) + [0, 1, 0]
    jp = rest + sway
    jp = jp - jp[:, :1] + root[:, None]
    return jp.reshape(n, -1).astype(np.float32), root.astype(np.float32)


def _turned(jp: np.ndarray, root: np.ndarray, angle: float, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(angle), math.sin(angle)
    m = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    p = jp.reshape(len(jp), -1, 3).astype(np.float64) @ m.T + shift
    return p.reshape(len(jp), -1).astype(np.float32), (root.astype(np.float64) @ m.T + shift).astype(np.float32)


def _bits(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, np.float64).view(np.uint64)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 30])
def test_quarter_table_is_the_interpolation_to_the_bit(n):
    rng = np.random.default_rng(n)
    jp, root = _motion(rng, n)
    c = pair_check.ClipArrays.of(jp, root)
    flat = np.concatenate([c.jp.reshape(n, -1), c.root], axis=1)
    t = rng.integers(0, 4 * (n - 1) + 1, (5, 11)) / 4
    assert np.array_equal(_bits(c.table[np.rint(4 * t).astype(int)]), _bits(pair_check._between(flat, t)))
    assert np.array_equal(_bits(c.table[::4]), _bits(pair_check._between(flat, np.arange(n, dtype=np.float64))))


def test_pruned_search_finds_what_the_full_check_finds(monkeypatch):
    """Copies turned, shifted, noisier and noisier (across both tolerances), trimmed by a whole or
    a quarter frame (interpolated), in two collections: find() gives to the bit what it gives
    with its lower bounds off (every pair not over BOUND_MARGIN fitted), fitting fewer pairs, and
    the same again with its caches holding one clip."""
    rng = np.random.default_rng(7)
    clips, prints = {}, []

    def add(jp, root, source, collection):
        row = len(prints)
        clips[row] = (jp, root)
        prints.append(duplicates.Print(row, source, len(jp), duplicates.fingerprint(jp, root), collection))

    for m in range(4):
        n = int(rng.integers(20, 40))
        jp, root = _motion(rng, n + 1)
        add(jp[:-1], root[:-1], f"orig{m}", "x")
        for k, noise in enumerate((0.0, 0.01, 0.02, 0.03, 0.04, 0.06)):
            tj, tr = _turned(jp, root, float(rng.uniform(-3, 3)), rng.normal(0, 1, 3) * [1, 0, 1])
            tj = tj + rng.normal(0, noise, tj.shape).astype(np.float32)
            if k % 3 == 1:  # a quarter frame later
                v = np.concatenate([tj, tr], axis=1).astype(np.float64)
                v = pair_check._between(v, np.arange(n) + 0.25).astype(np.float32)
                tj, tr = v[:, :-3], v[:, -3:]
            elif k % 3 == 2:  # a frame cut from the start
                tj, tr = tj[1:], tr[1:]
            else:
                tj, tr = tj[:-1], tr[:-1]
            add(tj, tr, f"copy{m}.{k}", "xy"[k % 2])

    fits = []
    fit = pair_check._fit
    monkeypatch.setattr(pair_check, "_fit", lambda *a: fits.append(1) or fit(*a))

    def run(load=lambda row: clips[row]):
        fits.clear()
        return duplicates.find(prints, load), len(fits)

    got, fitted = run()
    with monkeypatch.context() as m:
        m.setattr(pair_check, "PRUNE_EPS_M", math.inf)  # no pair given up on the lower bounds
        want, every = run()
    assert got == want and len(want) > 10
    assert 0 < fitted < every
    # errors(), the public check, agrees with what find() keeps
    for p in got:
        a, b = prints[p["a"]], prints[p["b"]]
        tol = pair_check.POSE_TOL_M if a.collection == b.collection else pair_check.CROSS_POSE_TOL_M
        pose, root, offset = pair_check.errors(*clips[a.row], *clips[b.row], pose_tol=tol)
        assert (round(pose, 4), round(root, 4), offset) == (p["pose_m"], p["root_m"], p["offset"])

    monkeypatch.setattr(duplicates, "CLIP_CACHE_BYTES", 1)
    monkeypatch.setattr(duplicates, "VERSION_CACHE_BYTES", 1)
    loads: list[int] = []
    assert run(lambda row: loads.append(row) or clips[row])[0] == got
    assert len(loads) > len(set(loads))  # clips left the cache and were read again


def test_pairs_checked_together_give_each_pair_its_own_answer_to_the_bit(monkeypatch):
    """verify() checks the pairs of the same two lengths together (check: one numpy call for a
    batch); every pair's (pose, root, offset), passing or not, is to the bit what check gives
    it alone, and verify() finds the same pairs with batches of one."""
    rng = np.random.default_rng(11)
    clips = []
    for _ in range(6):
        jp, root = _motion(rng, 31)
        clips.append(pair_check.ClipArrays.of(jp[:30], root[:30]))
        for noise in (0.0, 0.01, 0.03, 0.2):  # passing, near the tolerances, far from them
            tj, tr = _turned(jp, root, float(rng.uniform(-3, 3)), rng.normal(0, 1, 3) * [1, 0, 1])
            tj = tj + rng.normal(0, noise, tj.shape).astype(np.float32)
            cut = int(rng.integers(0, 2))  # a frame trimmed from the start, or none
            clips.append(pair_check.ClipArrays.of(tj[cut : cut + 30], tr[cut : cut + 30]))
    pairs = [(a, b, tol) for i, a in enumerate(clips) for b in clips[i + 1 :] for tol in (0.03, 0.05)]
    for prune in (False, True):
        together = pair_check.check(pairs, prune=prune)
        alone = [pair_check.check([p], prune=prune)[0] for p in pairs]
        assert _bits(np.array(together)).tolist() == _bits(np.array(alone)).tolist()
        assert sum(math.isfinite(r) for _, r, _ in together) > 10  # some pairs fitted
        assert sum(not math.isfinite(r) for _, r, _ in together) > 10  # some given up
    todo = [(i, j, 0.03) for i in range(len(clips)) for j in range(i + 1, len(clips))]
    load = [(c.jp.reshape(len(c.jp), -1), c.root) for c in clips]
    found = duplicates.verify(todo, load.__getitem__)
    monkeypatch.setattr(duplicates, "SCREEN_BYTES", 1)  # a batch of one pair
    assert duplicates.verify(todo, load.__getitem__) == found and len(found) > 5
