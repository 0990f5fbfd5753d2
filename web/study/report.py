"""`animgan study report`: the stored answers of a study turned into its results - MOS per method
with 95% bootstrap intervals, paired tests, agreement between raters (web.study.stats) - written
as results.json, report.md and mos.png (a bar chart like the paper's MOS figure), each atomically,
into STUDY/report/ or a folder of one's choosing."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from animgan.core.files import atomic_path, atomic_write_json, atomic_write_text
from animgan.web.study import design, stats
from animgan.web.study.store import Answer, Store

N_BOOT = 2000
PAIRS = (("stc", "cgan"), ("stc", "retrieval"), ("cgan", "retrieval"))  # the paper's claim first
COLOURS = {"retrieval": "#8c8c8c", "cgan": "#c53030", "stc": "#2b6cb0"}


def _num(x) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def analyse(study: design.Study, answers: list[Answer], n_boot: int = N_BOOT, seed: int = 0) -> dict:
    """The results of `answers` to `study` (pure: same inputs, same numbers)."""
    methods = list(design.METHODS)
    refs = [r.seq_id for r in study.references]
    raters = list(dict.fromkeys(a.rater for a in answers))
    cube = stats.score_cube([(a.rater, a.reference, a.method, a.score) for a in answers], methods, raters, refs)
    means = stats.mos(cube)
    ci = stats.bootstrap_mos(cube, n_boot, seed) if answers else np.full((len(methods), 2), np.nan)
    counts = np.sum(~np.isnan(cube), axis=(1, 2))
    per_ref = stats.per_reference(cube)
    per_rater = np.sum(~np.isnan(cube), axis=(0, 2))
    return {
        "question": design.QUESTION,
        "scale": [v for v, _ in design.SCALE],
        "n_answers": len(answers),
        "n_raters": len(raters),
        "raters_complete": int(np.sum(per_rater == study.n_trials)),
        "n_references": len(refs),
        "mos": {
            m: {
                "name": design.METHOD_NAMES[m],
                "mean": _num(means[i]),
                "lo": _num(ci[i, 0]),
                "hi": _num(ci[i, 1]),
                "answers": int(counts[i]),
            }
            for i, m in enumerate(methods)
        },
        "paired": stats.paired_tests(per_ref, methods, PAIRS),
        "agreement": stats.agreement(cube, [v for v, _ in design.SCALE]),
        "per_reference": {
            ref: {m: _num(per_ref[i, j]) for i, m in enumerate(methods)} | {"label": study.references[j].label}
            for j, ref in enumerate(refs)
        },
        "bootstrap": {"resamples": n_boot, "seed": seed, "over": "raters and references jointly", "level": 0.95},
        "tests": "Wilcoxon signed-rank, two-sided, on per-reference means over raters; Holm-adjusted over the pairs",
        "study": {"seed": study.seed, "created": study.created, **study.settings},
    }


def _fmt(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def _count(n: int, what: str) -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


def markdown(results: dict, chart: str | None = "mos.png") -> str:
    """report.md: the MOS table, the chart, the paired tests and the agreement."""
    mos, ag = results["mos"], results["agreement"]
    lines = [
        "# Rating study: semantic similarity to the reference",
        "",
        f'Question: "{results["question"]}" (1 = not similar at all ... 5 = same meaning).  '
        f"{_count(results['n_raters'], 'rater')} ({results['raters_complete']} answered every clip), "
        f"{results['n_references']} references, {results['n_answers']} answers.",
        "",
        "| method | MOS | 95% interval | answers |",
        "|---|---|---|---|",
    ]
    for m in mos.values():
        lines.append(f"| {m['name']} | {_fmt(m['mean'])} | {_fmt(m['lo'])} - {_fmt(m['hi'])} | {m['answers']} |")
    lines += [
        "",
        f"Intervals: percentile bootstrap, {results['bootstrap']['resamples']} resamples of raters and "
        "references jointly (each draw takes raters and references with replacement and averages every "
        "answer in the crossed sample).",
        "",
    ]
    if chart:
        lines += [f"![MOS per method]({chart})", ""]
    lines += [
        "## Paired comparisons",
        "",
        "Wilcoxon signed-rank (two-sided) on per-reference means over raters, first minus second; "
        "p adjusted over the three pairs by Holm.",
        "",
        "| pair | mean difference | references | W | p | p (Holm) |",
        "|---|---|---|---|---|---|",
    ]
    for p in results["paired"]:
        a, b = mos[p["a"]]["name"], mos[p["b"]]["name"]
        lines.append(
            f"| {a} - {b} | {_fmt(p['mean_difference'])} | {p['n_references']} | {_fmt(p['statistic'], 1)} "
            f"| {_fmt(p['p'], 3)} | {_fmt(p.get('p_holm'), 3)} |"
        )
    lines += [
        "",
        "## Agreement between raters",
        "",
        f"Krippendorff's alpha, ordinal: {_fmt(ag['krippendorff_alpha_ordinal'], 3)} (interval: "
        f"{_fmt(ag['krippendorff_alpha_interval'], 3)}), over {ag['items_rated_twice']} of {ag['items']} "
        "items (reference x method) rated by at least two raters; 1 is perfect agreement, 0 what chance gives.",
        "",
    ]
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    """A bar chart of the MOS per method with its 95% interval (the paper's MOS figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = list(results["mos"])
    mean = np.array([results["mos"][m]["mean"] or np.nan for m in ms], float)
    lo = np.array([results["mos"][m]["lo"] or np.nan for m in ms], float)
    hi = np.array([results["mos"][m]["hi"] or np.nan for m in ms], float)
    fig, ax = plt.subplots(figsize=(4.8, 3.6), dpi=120)
    x = np.arange(len(ms))
    ax.bar(x, np.nan_to_num(mean), color=[COLOURS[m] for m in ms], width=0.6)
    ax.errorbar(x, mean, yerr=[mean - lo, hi - mean], fmt="none", ecolor="black", capsize=5, lw=1.2)
    for xi, v in enumerate(mean):
        if np.isfinite(v):
            ax.text(xi, 0.1, f"{v:.2f}", ha="center", va="bottom", color="white", fontweight="bold")
    ax.set_xticks(x, [results["mos"][m]["name"].replace(" (", "\n(") for m in ms])
    ax.set_ylim(0, 5.2)
    ax.set_yticks(range(1, 6))
    ax.set_ylabel("MOS (1-5)")
    ax.set_title(
        f"Semantic similarity to the reference\n{_count(results['n_raters'], 'rater')}, "
        f"{_count(results['n_references'], 'reference')}, 95% CI",
        fontsize=10,
    )
    ax.spines[["top", "right"]].set_visible(False)
    fig.tight_layout()
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)


def write_report(folder: str | Path, out: str | Path | None = None, n_boot: int = N_BOOT) -> dict:
    """Analyse the study in `folder` and write results.json, report.md and mos.png to `out`
    (default STUDY/report).  Raises ValueError when nothing is answered yet."""
    folder = Path(folder)
    study = design.load(folder)
    answers = Store(folder / design.ANSWERS_FILE).answers()
    if not answers:
        raise ValueError(f"{folder}: no answers stored yet (serve it: animgan study serve {folder})")
    results = analyse(study, answers, n_boot)
    dest = Path(out) if out is not None else folder / "report"
    dest.mkdir(parents=True, exist_ok=True)
    atomic_write_json(dest / "results.json", results)
    plot(results, dest / "mos.png")
    atomic_write_text(dest / "report.md", markdown(results))
    return results
