"""The study's statistics as pure functions on a score cube (method, rater, reference; NaN where
a rater has not answered): mean opinion scores, their bootstrap intervals over raters and
references jointly, paired Wilcoxon signed-rank tests on per-reference means with Holm's
correction, and Krippendorff's alpha for agreement between raters.

Krippendorff's alpha is computed here (coincidence matrix, nominal / ordinal / interval metrics,
Krippendorff 2011, "Computing Krippendorff's alpha-reliability"): the PyPI package `krippendorff`
is GPL-3.0 (animgan is MIT) and needs Python 3.11 (animgan supports 3.10)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from itertools import combinations

import numpy as np


def score_cube(
    rows: Sequence[tuple[str, str, str, int]], methods: Sequence[str], raters: Sequence[str], refs: Sequence[str]
) -> np.ndarray:
    """(method, rater, reference) scores from (rater, reference, method, score) rows; NaN = none."""
    cube = np.full((len(methods), len(raters), len(refs)), np.nan)
    mi, ri, fi = ({v: i for i, v in enumerate(xs)} for xs in (methods, raters, refs))
    for rater, ref, method, score in rows:
        cube[mi[method], ri[rater], fi[ref]] = score
    return cube


def _nanmean(x: np.ndarray, axis) -> np.ndarray:
    with warnings.catch_warnings():  # an empty slice is NaN, said as "no answers"
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(x, axis=axis)


def mos(cube: np.ndarray) -> np.ndarray:
    """Mean opinion score per method over every answer."""
    return _nanmean(cube.reshape(len(cube), -1), axis=1)


def bootstrap_mos(cube: np.ndarray, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> np.ndarray:
    """(method, 2) percentile interval of the MOS when raters and references are resampled
    jointly: each draw takes raters with replacement and references with replacement, and
    averages every answer in the crossed sample (with the multiplicities drawn)."""
    m, r, f = cube.shape
    rng = np.random.default_rng(seed)
    wr = rng.multinomial(r, np.full(r, 1.0 / r), size=n_boot).astype(float)  # (B, R) times each rater drawn
    wf = rng.multinomial(f, np.full(f, 1.0 / f), size=n_boot).astype(float)  # (B, F)
    have = ~np.isnan(cube)
    num = np.einsum("br,mrf,bf->bm", wr, np.where(have, cube, 0.0), wf)
    den = np.einsum("br,mrf,bf->bm", wr, have.astype(float), wf)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = num / den
    tail = (1.0 - level) / 2 * 100
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanpercentile(means, [tail, 100 - tail], axis=0).T


def per_reference(cube: np.ndarray) -> np.ndarray:
    """(method, reference) mean over the raters who answered."""
    return _nanmean(cube, axis=1)


def holm(p: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values, in the given order."""
    p_arr = np.asarray(p, float)
    order = np.argsort(p_arr)
    adj = np.minimum(1.0, np.maximum.accumulate((len(p_arr) - np.arange(len(p_arr))) * p_arr[order]))
    out = np.empty_like(adj)
    out[order] = adj
    return [float(x) for x in out]


def paired_tests(
    per_ref: np.ndarray, methods: Sequence[str], pairs: Sequence[tuple[str, str]] | None = None
) -> list[dict]:
    """Wilcoxon signed-rank (two-sided) between the `pairs` of methods (default: every pair) on
    the references both were rated on, first method minus second; Holm-adjusted over the pairs."""
    from scipy.stats import wilcoxon

    index = {m: i for i, m in enumerate(methods)}
    out = []
    for a, b in [(index[x], index[y]) for x, y in pairs] if pairs else combinations(range(len(methods)), 2):
        both = ~np.isnan(per_ref[a]) & ~np.isnan(per_ref[b])
        d = per_ref[a, both] - per_ref[b, both]
        row: dict = {"a": methods[a], "b": methods[b], "n_references": int(both.sum())}
        row["mean_difference"] = float(d.mean()) if len(d) else None
        if not np.any(d != 0):  # no difference at all (or no pairs): nothing to rank
            row |= {"statistic": None, "p": 1.0 if len(d) else None}
        else:
            with warnings.catch_warnings():  # ties and zeros: scipy says it falls back to the normal approximation
                warnings.simplefilter("ignore")
                res = wilcoxon(per_ref[a, both], per_ref[b, both])
            row |= {"statistic": float(res.statistic), "p": float(res.pvalue)}
        out.append(row)
    tested = [i for i, r in enumerate(out) if r["p"] is not None]
    for i, q in zip(tested, holm([out[i]["p"] for i in tested])):
        out[i]["p_holm"] = q
    return out


def _delta2(values: np.ndarray, n_c: np.ndarray, metric: str) -> np.ndarray:
    """The squared difference between every two values under `metric`."""
    if metric == "nominal":
        return 1.0 - np.eye(len(values))
    if metric == "interval":
        return (values[:, None] - values[None, :]) ** 2
    if metric == "ordinal":  # ranks between the two values, weighted by how often each is used
        cs = np.concatenate([[0.0], np.cumsum(n_c)])
        lo = np.minimum.outer(np.arange(len(values)), np.arange(len(values)))
        hi = np.maximum.outer(np.arange(len(values)), np.arange(len(values)))
        return (cs[hi + 1] - cs[lo] - (n_c[lo] + n_c[hi]) / 2) ** 2
    raise ValueError(f"metric must be nominal, ordinal or interval, not {metric!r}")


def krippendorff_alpha(data: np.ndarray, values: Sequence[float], metric: str = "ordinal") -> float | None:
    """Krippendorff's alpha of (coder, unit) ratings (NaN = not rated) on the scale `values`;
    None when fewer than two values were ever paired (agreement is undefined)."""
    v = np.asarray(values, float)
    counts = (np.asarray(data, float)[..., None] == v).sum(axis=0)  # (unit, value) ratings per unit
    m_u = counts.sum(axis=1)
    counts, m_u = counts[m_u >= 2], m_u[m_u >= 2]  # a unit rated once pairs with nothing
    if len(m_u) == 0:
        return None
    w = 1.0 / (m_u - 1)
    o = np.einsum("uc,uk,u->ck", counts, counts, w) - np.diag((counts * w[:, None]).sum(axis=0))
    n_c = o.sum(axis=1)
    n = n_c.sum()
    d2 = _delta2(v, n_c, metric)
    expected = (np.outer(n_c, n_c) * d2).sum() / (n - 1)
    if expected == 0:
        return None
    return float(1.0 - (o * d2).sum() / expected)


def agreement(cube: np.ndarray, values: Sequence[float]) -> dict:
    """Krippendorff's alpha between raters, units = (method, reference) items."""
    m, r, f = cube.shape
    data = cube.transpose(1, 0, 2).reshape(r, m * f)  # (rater, item)
    pairable = int((np.sum(~np.isnan(data), axis=0) >= 2).sum())
    return {
        "krippendorff_alpha_ordinal": krippendorff_alpha(data, values, "ordinal"),
        "krippendorff_alpha_interval": krippendorff_alpha(data, values, "interval"),
        "items": m * f,
        "items_rated_twice": pairable,
        "raters": r,
    }
