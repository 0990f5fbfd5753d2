"""The evaluation's report: the Markdown tables and verdict written beside results.json, and its
figures (metric bars, clips side by side)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from animgan.core.motion import Clip
from animgan.ops import kinematics

METRIC_DOC = {
    "fid": ("FID vs real train (lower better)", "recogniser features; real train bootstrapped per repeat"),
    "diversity": ("Diversity (close to real)", "200 pairs or N if fewer"),
    "multimodality": ("Multimodality (close to real)", "20 pairs per reference label"),
    "agreement": ("Recogniser agreement (higher)", "predicted label == reference label"),
    "feature_distance": ("Feature distance to ref (lower)", "||f(x) - f(ref)||"),
    "speed": ("Mean joint speed m/s", "hip-relative, 5 fps"),
    "speed_ratio": ("Speed ratio gen/ref (1 best)", "mean hip-relative joint speed"),
    "dtw_main": ("DTW main joints m (lower)", "reference's main joints, hip-relative"),
    "jitter": ("Jitter m/s^3 (close to real)", "mean |third difference| * fps^3"),
    "skating": ("Foot skating m/s (lower)", "horizontal foot speed within 5 cm of rest height"),
    "contact": ("Foot contact fraction (close to real)", "ankle/toe samples within 5 cm of rest height"),
    "bone_error": ("Bone length error m (max)", "vs |skeleton.OFFSETS|"),
    "sample_spread": ("Sample spread (noise use)", "feature distance of two samples of one reference"),
}


def _fmt(iv: dict) -> str:
    if iv["mean"] is None:
        return "n/a"
    m, h = iv["mean"], iv["hi"] - iv["mean"]
    return f"{m:.3g} ± {h:.2g}"


def _ref_words(results: dict) -> str:
    src = results.get("references_from") or {}
    left = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in (src.get("left_out") or {}).items() if n)
    where = (
        "test references"
        if src.get("split", "test") == "test"
        else f"references from the separate build `{src.get('build')}`"
    )
    return where + (f" ({left} left out)" if left else "")


def markdown_report(results: dict, figures: bool = True) -> str:
    s, rg = results["summary"], results["recogniser"]
    names = list(s)
    lines = [
        "# animgan evaluation",
        "",
        f"Data set `{results['shards']}` (version {results['dataset_version'][:12]}), "
        f"{results['n_refs']} {_ref_words(results)}, {results['repeats']} repeats (mean ± 95% half-width, "
        f"1.96 std/sqrt(n)), noise baseline sigma {results['noise_sigma']} per quaternion component; "
        f"labels from the `{results.get('label_field', 'label')}` column; generated feet "
        + (
            "planted (`animgan generate`'s foot cleanup)."
            if results.get("foot_cleanup", False)
            else "as the generator made them (no foot cleanup)."
        ),
        "",
        f"Recogniser (GRU on hip-relative positions, {rg['feature_dim']}-d features): train accuracy "
        f"{rg.get('train_accuracy', float('nan')):.3f}, val {rg.get('val_accuracy') or float('nan'):.3f}, "
        f"test {rg.get('test_accuracy') or float('nan'):.3f}.",
        "",
        "| metric | " + " | ".join(names) + " | definition |",
        "|---|" + "---|" * len(names) + "---|",
    ]
    v = results.get("verdict") or verdict(s)
    lines[-2:-2] = [v["text"], ""]
    if results["n_refs"] <= rg["feature_dim"]:
        lines[-2:-2] = [
            f"Caution: {results['n_refs']} test references for {rg['feature_dim']}-d features: FID, "
            "Diversity and Multimodality rest on a rank-deficient covariance / few pairs "
            "and are unreliable here.",
            "",
        ]
    for k, (title, doc) in METRIC_DOC.items():
        if k in s[names[0]]:
            lines.append(f"| {title} | " + " | ".join(_fmt(s[n][k]) for n in names) + f" | {doc} |")
    lines += [
        "",
        "`real` is the reference itself, so its similarity columns (feature distance, DTW, "
        "speed ratio) are trivially perfect; `retrieval` is the real-vs-real similarity level.",
        "",
    ]
    if figures:
        lines += ["![metrics](metrics.png)", "", "![clips](clips.png)", ""]
    return "\n".join(lines)


def _lower(a: dict, b: dict) -> str:
    """'lower' / 'higher' / 'tie' for interval a against b (95% intervals that do not overlap)."""
    if a["mean"] is None or b["mean"] is None:
        return "n/a"
    if a["hi"] < b["lo"]:
        return "lower"
    if a["lo"] > b["hi"]:
        return "higher"
    return "tie"


def verdict(summary: dict) -> dict:
    """The paper's claim, tested on the numbers: STC-GAN is closer to the reference than C-GAN
    (lower feature distance and main-joint DTW, higher recogniser agreement) while staying as
    realistic (FID not higher).  'Closer' and 'higher' need non-overlapping 95% intervals."""
    if "stc" not in summary or "cgan" not in summary:
        return {"decided": False, "text": "No C-GAN run was given: the paper's comparison is not made."}
    st, cg = summary["stc"], summary["cgan"]
    sim = {
        "feature_distance": _lower(st["feature_distance"], cg["feature_distance"]) == "lower",
        "dtw_main": _lower(st["dtw_main"], cg["dtw_main"]) == "lower",
        "agreement": _lower(st["agreement"], cg["agreement"]) == "higher",
    }
    fid_cmp = _lower(st["fid"], cg["fid"])
    realistic = fid_cmp in ("lower", "tie")
    closer = all(sim.values())
    yes = closer and realistic
    f = lambda k, n: f"{summary[n][k]['mean']:.3g}"  # noqa: E731
    text = (
        f"**STC-GAN {'beats' if yes else 'does not beat'} C-GAN** on similarity to the reference "
        f"while staying as realistic. Similarity: feature distance {f('feature_distance', 'stc')} vs "
        f"{f('feature_distance', 'cgan')}, main-joint DTW {f('dtw_main', 'stc')} vs {f('dtw_main', 'cgan')} m, "
        f"agreement {f('agreement', 'stc')} vs {f('agreement', 'cgan')} "
        f"({'closer on all three' if closer else 'not closer on: ' + ', '.join(k for k, v in sim.items() if not v)}). "
        f"Realism: FID {f('fid', 'stc')} vs {f('fid', 'cgan')} ({fid_cmp} for STC-GAN; real clips "
        f"{f('fid', 'real')})."
    )
    return {"decided": True, "stc_beats_cgan": yes, "closer": sim, "fid": fid_cmp, "text": text}


def plot_metrics(summary: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(summary)
    keys = [k for k in METRIC_DOC if k in summary[names[0]]]
    cols = 4
    rows = -(-len(keys) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    for ax, k in zip(axes.flat, keys):
        m = np.array([summary[n][k]["mean"] if summary[n][k]["mean"] is not None else np.nan for n in names])
        h = np.array(
            [summary[n][k]["hi"] - summary[n][k]["mean"] if summary[n][k]["mean"] is not None else 0 for n in names]
        )
        ax.bar(
            names, m, yerr=h, capsize=3, color=["0.5", "tab:green", "tab:orange", "tab:blue", "tab:red"][: len(names)]
        )
        ax.set_title(METRIC_DOC[k][0], fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(keys) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_clips(
    refs: list[Clip], samples: dict[str, list], path: Path, n_poses: int = 4, view_deg: float = 30.0
) -> Path:
    """Rows: references; columns: candidates; each panel overlays `n_poses` evenly spaced poses
    (lighter = earlier), oblique view about Y."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from animgan.model.preview import BONES

    names = list(samples)
    a = np.radians(view_deg)
    fig, axes = plt.subplots(len(refs), len(names), figsize=(2.2 * len(names), 2.6 * len(refs)), squeeze=False)
    for r, ref in enumerate(refs):
        for c, n in enumerate(names):
            rot, root = samples[n][r][0]
            pos = kinematics.forward_kinematics(rot, root, with_end_sites=True)
            pos = pos - pos[:1, :1] * np.array([1.0, 0.0, 1.0])
            u, v = pos[..., 0] * np.cos(a) + pos[..., 2] * np.sin(a), pos[..., 1]
            ax = axes[r, c]
            for k, t in enumerate(np.linspace(0, len(pos) - 1, n_poses).round().astype(int)):
                for j, q in BONES:
                    ax.plot(
                        [u[t, j], u[t, q]],
                        [v[t, j], v[t, q]],
                        "-",
                        lw=1.5,
                        color=plt.cm.viridis(k / max(n_poses - 1, 1)),
                    )
            ax.set_aspect("equal"), ax.set_xticks([]), ax.set_yticks([])
            ax.set_title(
                f"{n}\n{' / '.join(x for x in (ref.provenance.label, ref.provenance.style) if x)}" if c == 0 else n,
                fontsize=7,
            )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
