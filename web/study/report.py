"""`animgan study report`: the stored answers of a study turned into its results - per question
(similarity to the reference, quality), MOS per method with 95% bootstrap intervals, paired tests,
agreement between raters (web.study.stats) - written as results.json, report.md and mos.png (bar
charts like the paper's MOS figure, a panel per question), each atomically, into STUDY/report/ or
a folder of one's choosing.  Answers from before the quality question count for similarity only."""

from __future__ import annotations

from collections import Counter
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


def _mos(cube: np.ndarray, ci: np.ndarray) -> dict:
    """Per method (the cube's first axis, in METHODS order): its MOS, interval and answers."""
    means, counts = stats.mos(cube), np.sum(~np.isnan(cube), axis=(1, 2))
    return {
        m: {
            "name": design.METHOD_NAMES[m],
            "mean": _num(means[i]),
            "lo": _num(ci[i, 0]),
            "hi": _num(ci[i, 1]),
            "answers": int(counts[i]),
        }
        for i, m in enumerate(design.METHODS)
    }


def _question(study: design.Study, answers: list[Answer], q: design.Question, n_boot: int, seed: int) -> dict:
    """One question's results: MOS per method with its interval, paired tests, agreement."""
    methods = list(design.METHODS)
    refs = [r.seq_id for r in study.references]
    scored = [(a.rater, a.reference, a.method, getattr(a, q.key)) for a in answers if getattr(a, q.key) is not None]
    raters = list(dict.fromkeys(r for r, *_ in scored))
    cube = stats.score_cube(scored, methods, raters, refs)
    ci = stats.bootstrap_mos(cube, n_boot, seed) if scored else np.full((len(methods), 2), np.nan)
    per_ref = stats.per_reference(cube)
    return {
        "name": q.name,
        "question": q.text,
        "scale": q.values,
        "scale_labels": {str(v): text for v, text in q.scale},
        "n_answers": len(scored),
        "n_raters": len(raters),
        "mos": _mos(cube, ci),
        "paired": stats.paired_tests(per_ref, methods, PAIRS),
        "agreement": stats.agreement(cube, q.values),
        "per_reference": {
            ref: {m: _num(per_ref[i, j]) for i, m in enumerate(methods)} | {"label": study.references[j].label}
            for j, ref in enumerate(refs)
        },
    }


def analyse(study: design.Study, answers: list[Answer], n_boot: int = N_BOOT, seed: int = 0) -> dict:
    """The results of `answers` to `study` (pure: same inputs, same numbers), per question under
    "questions"; the top-level "question", "scale", "mos", "paired", "agreement" and
    "per_reference" are the similarity question's, where they were when it was the only one."""
    per_q = {q.key: _question(study, answers, q, n_boot, seed) for q in design.QUESTIONS}
    sim = per_q["similarity"]
    per_rater = Counter(a.rater for a in answers)
    return {
        "question": sim["question"],
        "scale": sim["scale"],
        "n_answers": len(answers),
        "n_similarity_only": sum(a.quality is None for a in answers),  # given before quality was asked
        "n_raters": len(per_rater),
        "raters_complete": sum(n == study.n_trials for n in per_rater.values()),
        "n_references": len(study.references),
        "questions": per_q,
        "mos": sim["mos"],
        "paired": sim["paired"],
        "agreement": sim["agreement"],
        "per_reference": sim["per_reference"],
        "bootstrap": {"resamples": n_boot, "seed": seed, "over": "raters and references jointly", "level": 0.95},
        "tests": "Wilcoxon signed-rank, two-sided, on per-reference means over raters; Holm-adjusted over the pairs",
        "study": {"seed": study.seed, "created": study.created, **study.settings},
    }


def _fmt(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def _count(n: int, what: str) -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


def _questions_md(results: dict) -> list[str]:
    lines = []
    for key, q in results["questions"].items():
        first, last = q["scale"][0], q["scale"][-1]
        lines.append(
            f'- **{q["name"]}** (`{key}`): "{q["question"]}" ({first} = {q["scale_labels"][str(first)].lower()} '
            f"... {last} = {q['scale_labels'][str(last)].lower()})"
        )
    return lines


def _mos_table(results: dict) -> list[str]:
    """One row per method: each question's MOS, interval and answers side by side."""
    qs = results["questions"]
    head = "| method | " + " | ".join(f"{key} MOS | 95% interval | answers" for key in qs) + " |"
    lines = [head, "|---|" + "---|---|---|" * len(qs)]
    for m, name in design.METHOD_NAMES.items():
        cells = [
            f"{_fmt(r['mean'])} | {_fmt(r['lo'])} - {_fmt(r['hi'])} | {r['answers']}"
            for r in (q["mos"][m] for q in qs.values())
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def _paired_md(q: dict) -> list[str]:
    lines = [
        f"### {q['name']}",
        "",
        "| pair | mean difference | references | W | p | p (Holm) |",
        "|---|---|---|---|---|---|",
    ]
    for p in q["paired"]:
        a, b = q["mos"][p["a"]]["name"], q["mos"][p["b"]]["name"]
        lines.append(
            f"| {a} - {b} | {_fmt(p['mean_difference'])} | {p['n_references']} | {_fmt(p['statistic'], 1)} "
            f"| {_fmt(p['p'], 3)} | {_fmt(p.get('p_holm'), 3)} |"
        )
    return [*lines, ""]


def _agreement_md(results: dict) -> list[str]:
    lines = [
        "| question | alpha (ordinal) | alpha (interval) | items rated twice |",
        "|---|---|---|---|",
    ]
    for q in results["questions"].values():
        ag = q["agreement"]
        lines.append(
            f"| {q['name']} | {_fmt(ag['krippendorff_alpha_ordinal'], 3)} | "
            f"{_fmt(ag['krippendorff_alpha_interval'], 3)} | {ag['items_rated_twice']} of {ag['items']} |"
        )
    return lines


def markdown(results: dict, chart: str | None = "mos.png") -> str:
    """report.md: the questions, the MOS table, the chart, the paired tests and the agreement."""
    old = results["n_similarity_only"]
    lines = [
        "# Rating study: similarity to the reference and quality",
        "",
        "Each motion to rate is asked two questions, each on a 1-5 scale:",
        "",
        *_questions_md(results),
        "",
        f"{_count(results['n_raters'], 'rater')} ({results['raters_complete']} answered every clip), "
        f"{results['n_references']} references, {_count(results['n_answers'], 'answer')}"
        + (f" ({old} given before the quality question was asked: similarity only)." if old else "."),
        "",
        *_mos_table(results),
        "",
        f"Intervals: percentile bootstrap, {results['bootstrap']['resamples']} resamples of raters and "
        "references jointly (each draw takes raters and references with replacement and averages every "
        "answer in the crossed sample).",
        "",
    ]
    if chart:
        lines += [f"![MOS per method and question]({chart})", ""]
    lines += [
        "## Paired comparisons",
        "",
        "Wilcoxon signed-rank (two-sided) on per-reference means over raters, first minus second; "
        "p adjusted over the three pairs by Holm, per question.",
        "",
    ]
    for q in results["questions"].values():
        lines += _paired_md(q)
    lines += [
        "## Agreement between raters",
        "",
        "Krippendorff's alpha over the items (reference x method) rated by at least two raters; "
        "1 is perfect agreement, 0 what chance gives.",
        "",
        *_agreement_md(results),
        "",
    ]
    return "\n".join(lines)


def _bars(ax, q: dict) -> None:
    """One question's bars: the MOS per method with its 95% interval."""
    ms = list(q["mos"])
    mean = np.array([q["mos"][m]["mean"] or np.nan for m in ms], float)
    lo = np.array([q["mos"][m]["lo"] or np.nan for m in ms], float)
    hi = np.array([q["mos"][m]["hi"] or np.nan for m in ms], float)
    x = np.arange(len(ms))
    ax.bar(x, np.nan_to_num(mean), color=[COLOURS[m] for m in ms], width=0.6)
    ax.errorbar(x, mean, yerr=[mean - lo, hi - mean], fmt="none", ecolor="black", capsize=5, lw=1.2)
    for xi, v in enumerate(mean):
        if np.isfinite(v):
            ax.text(xi, 0.1, f"{v:.2f}", ha="center", va="bottom", color="white", fontweight="bold")
    ax.set_xticks(x, [q["mos"][m]["name"].replace(" (", "\n(") for m in ms])
    ax.set_ylim(0, 5.2)
    ax.set_yticks(range(1, 6))
    ax.set_title(q["name"], fontsize=10)
    ax.spines[["top", "right"]].set_visible(False)


def plot(results: dict, path: Path) -> None:
    """The MOS per method with its 95% interval, a panel per question (the paper's MOS figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qs = list(results["questions"].values())
    fig, axes = plt.subplots(1, len(qs), figsize=(4.4 * len(qs), 3.6), dpi=120, sharey=True)
    for ax, q in zip(np.atleast_1d(axes), qs):
        _bars(ax, q)
    np.atleast_1d(axes)[0].set_ylabel("MOS (1-5)")
    fig.suptitle(
        f"{_count(results['n_raters'], 'rater')}, {_count(results['n_references'], 'reference')}, 95% CI", fontsize=10
    )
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
