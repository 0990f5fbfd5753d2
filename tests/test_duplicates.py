"""The near-duplicate search's shortcuts (pipeline.duplicates.find) change nothing it finds: the
per-clip quarter-frame table is the interpolation to the bit, and the pairs given up before the
fit by their lower bounds are pairs the full check rejects."""

from __future__ import annotations

import math

import numpy as np
import pytest

from animgan.pipeline import duplicates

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
    c = duplicates._Clip.of(jp, root)
    flat = np.concatenate([c.jp.reshape(n, -1), c.root], axis=1)
    t = rng.integers(0, 4 * (n - 1) + 1, (5, 11)) / 4
    assert np.array_equal(_bits(c.table[np.rint(4 * t).astype(int)]), _bits(duplicates._between(flat, t)))
    assert np.array_equal(_bits(c.table[::4]), _bits(duplicates._between(flat, np.arange(n, dtype=np.float64))))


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
                v = duplicates._between(v, np.arange(n) + 0.25).astype(np.float32)
                tj, tr = v[:, :-3], v[:, -3:]
            elif k % 3 == 2:  # a frame cut from the start
                tj, tr = tj[1:], tr[1:]
            else:
                tj, tr = tj[:-1], tr[:-1]
            add(tj, tr, f"copy{m}.{k}", "xy"[k % 2])

    fits = []
    fit = duplicates._fit
    monkeypatch.setattr(duplicates, "_fit", lambda *a: fits.append(1) or fit(*a))

    def run(load=lambda row: clips[row]):
        fits.clear()
        return duplicates.find(prints, load), len(fits)

    got, fitted = run()
    with monkeypatch.context() as m:
        m.setattr(duplicates, "PRUNE_EPS_M", math.inf)  # no pair given up on the lower bounds
        want, every = run()
    assert got == want and len(want) > 10
    assert 0 < fitted < every
    # errors(), the public check, agrees with what find() keeps
    for p in got:
        a, b = prints[p["a"]], prints[p["b"]]
        tol = duplicates.POSE_TOL_M if a.collection == b.collection else duplicates.CROSS_POSE_TOL_M
        pose, root, offset = duplicates.errors(*clips[a.row], *clips[b.row], pose_tol=tol)
        assert (round(pose, 4), round(root, 4), offset) == (p["pose_m"], p["root_m"], p["offset"])

    monkeypatch.setattr(duplicates, "CLIP_CACHE_BYTES", 1)
    monkeypatch.setattr(duplicates, "VERSION_CACHE_BYTES", 1)
    loads: list[int] = []
    assert run(lambda row: loads.append(row) or clips[row])[0] == got
    assert len(loads) > len(set(loads))  # clips left the cache and were read again
