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
    "d_reference": ("Distance to reference m", "mean joint distance, hip-relative FK positions, frame by frame"),
    "d_nearest_train": (
        "Distance to nearest train clip m (novelty)",
        "the same, resampled to 32 frames; real: the reference's own",
    ),
    "sample_spread": ("Sample spread m (variety)", "distance between two samples of one reference"),
    "err_hands": ("Hands' distance to reference m", "hands only"),
    "err_arms": ("Arms' distance to reference m", "shoulders, upper arms, forearms"),
    "err_legs": ("Legs' distance to reference m", "upper legs, legs, feet, toes"),
    "err_spine": ("Spine's distance to reference m", "spine, chest, neck, head"),
    "dtw": ("DTW m (lower)", "the joints results.json's dtw_joints names, hip-relative"),
    "dtw_main": ("DTW main joints m (lower)", "reference's main joints, hip-relative"),
    "jitter": ("Jitter m/s^3 (close to real)", "mean |third difference| * fps^3"),
    "skating": ("Foot skating m/s (lower)", "horizontal foot speed within 5 cm of rest height"),
    "contact": ("Foot contact fraction (close to real)", "ankle/toe samples within 5 cm of rest height"),
    "bone_error": ("Bone length error m (max)", "vs |skeleton.OFFSETS|"),
    "feature_spread": ("Feature spread (noise use)", "feature distance of two samples of one reference"),
    "speed_ratio_min": ("Speed ratio, slowest label", "per-label mean of gen/ref speed, the lowest"),
    "speed_ratio_max": ("Speed ratio, fastest label", "per-label mean of gen/ref speed, the highest"),
}

# What "the generator earns its place" requires of STC-GAN on one reference set (issue 33's
# targets); model.report.verdict checks each and says which hold.
TARGETS = {
    "fid_x_real": 1.5,  # FID at most 1.5 x the real clips'
    "agreement_x_real": 0.9,  # agreement at least 0.9 x the real clips'
    "spread_m": 0.072,  # two samples of one reference at least 7.2 cm apart (1.5 x the 4.8 cm measured on e2a30b0)
    "arms_x_legs": 2.0,  # hands and arms within 2 x the legs' distance to the reference
    "contact_abs": 0.15,  # foot contact fraction within 0.15 of real
    "jitter_rel": 0.25,  # jitter within 25% of real
    "speed_ratio": (0.8, 1.25),  # for every label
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
    if v.get("checks"):
        lines[-2:-2] = [
            f"**The generator {'earns' if v.get('earns_its_place') else 'does not earn'} its place** "
            "on these references (every check below must hold; issue 33's targets):",
            "",
            *[f"- {'yes' if ok else 'NO'}: {v['why'][k]}" for k, ok in v["checks"].items()],
            "",
            f"Distances: {results.get('distances', '')}; DTW over {results.get('dtw_joints', 'all joints')}.",
            "",
        ]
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
        lines += ["![metrics](metrics.png)", "", "![clips](clips.png)", "", "![contact sheet](contact_sheet.png)", ""]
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


def _m(summary: dict, name: str, key: str) -> float:
    iv = summary.get(name, {}).get(key) or {}
    return float("nan") if iv.get("mean") is None else float(iv["mean"])


def earns_its_place(summary: dict, targets: dict = TARGETS) -> tuple[dict[str, bool], dict[str, str]]:
    """Issue 33's checks of STC-GAN on one reference set: closer to the reference than C-GAN;
    as realistic and recognisable as the matched copy at the same distance, and better on one
    of the two (a copy ties itself: it cannot pass); the targets against the real clips; variety;
    novelty.  -> ({check: holds}, {check: why, in words and numbers})."""
    st, f = summary["stc"], lambda n, k: _m(summary, n, k)  # noqa: E731
    checks, why = {}, {}

    def check(name: str, ok: bool, text: str) -> None:
        checks[name], why[name] = bool(ok), text

    if "cgan" in summary:
        c = _lower(st["d_reference"], summary["cgan"]["d_reference"])
        check(
            "closer_than_cgan",
            c == "lower",
            f"closer to the reference than C-GAN: {f('stc', 'd_reference'):.3f} vs {f('cgan', 'd_reference'):.3f} m ({c})",
        )
    if "perturbed" in summary:
        cp = summary["perturbed"]
        fid_c, agr_c = _lower(st["fid"], cp["fid"]), _lower(st["agreement"], cp["agreement"])
        check(
            "fid_vs_copy",
            fid_c != "higher",
            f"FID no worse than the matched copy's: {f('stc', 'fid'):.3g} vs {f('perturbed', 'fid'):.3g} ({fid_c})",
        )
        check(
            "agreement_vs_copy",
            agr_c != "lower",
            f"agreement no worse than the matched copy's: {f('stc', 'agreement'):.3g} vs {f('perturbed', 'agreement'):.3g} ({agr_c})",
        )
        check(
            "better_than_copy",
            fid_c == "lower" or agr_c == "higher",
            "better than the matched copy on FID or agreement (non-overlapping intervals: a copy only ties)",
        )
    check(
        "fid_vs_real",
        f("stc", "fid") <= targets["fid_x_real"] * f("real", "fid"),
        f"FID at most {targets['fid_x_real']} x real's: {f('stc', 'fid'):.3g} vs {f('real', 'fid'):.3g}",
    )
    check(
        "agreement_vs_real",
        f("stc", "agreement") >= targets["agreement_x_real"] * f("real", "agreement"),
        f"agreement at least {targets['agreement_x_real']} x real's: {f('stc', 'agreement'):.3g} vs {f('real', 'agreement'):.3g}",
    )
    check(
        "variety",
        f("stc", "sample_spread") >= targets["spread_m"],
        f"two samples of a reference at least {targets['spread_m'] * 100:.1f} cm apart: {f('stc', 'sample_spread') * 100:.1f} cm",
    )
    check(
        "novelty",
        f("stc", "d_nearest_train") > f("real", "d_nearest_train"),
        f"farther from the nearest train clip than the reference itself: {f('stc', 'd_nearest_train'):.3f} vs {f('real', 'd_nearest_train'):.3f} m",
    )
    upper = max(f("stc", "err_hands"), f("stc", "err_arms"))
    check(
        "arms",
        upper <= targets["arms_x_legs"] * f("stc", "err_legs"),
        f"hands and arms within {targets['arms_x_legs']} x the legs' distance: {upper:.3f} vs {f('stc', 'err_legs'):.3f} m",
    )
    check(
        "contact",
        abs(f("stc", "contact") - f("real", "contact")) <= targets["contact_abs"],
        f"foot contact within {targets['contact_abs']} of real: {f('stc', 'contact'):.2f} vs {f('real', 'contact'):.2f}",
    )
    check(
        "jitter",
        abs(f("stc", "jitter") - f("real", "jitter")) <= targets["jitter_rel"] * f("real", "jitter"),
        f"jitter within {targets['jitter_rel']:.0%} of real: {f('stc', 'jitter'):.3g} vs {f('real', 'jitter'):.3g}",
    )
    lo, hi = targets["speed_ratio"]
    check(
        "speed",
        lo <= f("stc", "speed_ratio_min") and f("stc", "speed_ratio_max") <= hi,
        f"speed ratio within {lo}-{hi} for every label: {f('stc', 'speed_ratio_min'):.2f}-{f('stc', 'speed_ratio_max'):.2f}",
    )
    return checks, why


def verdict(summary: dict) -> dict:
    """The paper's claim, tested on the numbers: STC-GAN is closer to the reference than C-GAN
    (lower feature distance and DTW, higher recogniser agreement) while staying as realistic
    (FID not higher); 'closer' and 'higher' need non-overlapping 95% intervals.  With the
    novelty metrics and the matched copy in the summary, also issue 33's checks
    (`earns_its_place`): `earns_its_place` is True only when every one holds."""
    if "stc" not in summary or "cgan" not in summary:
        return {"decided": False, "text": "No C-GAN run was given: the paper's comparison is not made."}
    st, cg = summary["stc"], summary["cgan"]
    d = "dtw" if "dtw" in st else "dtw_main"
    sim = {
        "feature_distance": _lower(st["feature_distance"], cg["feature_distance"]) == "lower",
        d: _lower(st[d], cg[d]) == "lower",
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
        f"{f('feature_distance', 'cgan')}, DTW {f(d, 'stc')} vs {f(d, 'cgan')} m, "
        f"agreement {f('agreement', 'stc')} vs {f('agreement', 'cgan')} "
        f"({'closer on all three' if closer else 'not closer on: ' + ', '.join(k for k, v in sim.items() if not v)}). "
        f"Realism: FID {f('fid', 'stc')} vs {f('fid', 'cgan')} ({fid_cmp} for STC-GAN; real clips "
        f"{f('fid', 'real')})."
    )
    out = {"decided": True, "stc_beats_cgan": yes, "closer": sim, "fid": fid_cmp, "text": text}
    if "d_reference" in st and "perturbed" in summary:
        checks, why = earns_its_place(summary)
        out.update(checks=checks, why=why, earns_its_place=all(checks.values()))
    return out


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


def _side(j: int) -> str:
    """'left', 'right' or 'centre' for a figure point (joints, then End Sites: head, hands, toes)."""
    from animgan.core import skeleton as sk

    names = list(sk.JOINTS) + ["HeadEnd", "LeftHandEnd", "RightHandEnd", "LeftToeEnd", "RightToeEnd"]
    return "left" if names[j].startswith("Left") else "right" if names[j].startswith("Right") else "centre"


def plot_contact_sheet(
    refs: list[Clip], columns: dict[str, list[tuple[np.ndarray, np.ndarray]]], path: Path, n_frames: int = 6
) -> Path:
    """Rows: references; columns: the reference and each candidate sample (`columns[name][row]`
    = (rotations, root)); each panel a filmstrip of `n_frames` evenly spaced poses, side by side
    from the front, the floor (y = 0) drawn, the left limbs blue and the right red: arms held out
    or damped, a stoop lost and feet floating off the floor show as they are."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from animgan.model.preview import BONES

    colour = {"left": "tab:blue", "right": "tab:red", "centre": "0.25"}
    names = ["reference", *columns]
    fig, axes = plt.subplots(len(refs), len(names), figsize=(2.9 * len(names), 2.1 * len(refs)), squeeze=False)
    for r, ref in enumerate(refs):
        for c, n in enumerate(names):
            rot, root = (ref.rotations, ref.root_position) if n == "reference" else columns[n][r]
            pos = kinematics.forward_kinematics(np.asarray(rot, np.float64), np.asarray(root, np.float64), True)
            ax = axes[r, c]
            for k, t in enumerate(np.linspace(0, len(pos) - 1, n_frames).round().astype(int)):
                p = pos[t] - pos[t, 0] * np.array([1.0, 0.0, 1.0])  # each pose over its own floor point
                for j, q in BONES:
                    ax.plot(
                        [p[j, 0] + 0.8 * k, p[q, 0] + 0.8 * k], [p[j, 1], p[q, 1]], "-", lw=1.3, color=colour[_side(j)]
                    )
            ax.axhline(0.0, color="0.6", lw=0.8)
            ax.set_xlim(-0.6, 0.8 * (n_frames - 1) + 0.6), ax.set_ylim(-0.1, 1.95)
            ax.set_aspect("equal"), ax.set_xticks([]), ax.set_yticks([])
            what = " / ".join(x for x in (ref.provenance.label, ref.provenance.style) if x)
            ax.set_title(f"{n}: {what}" if c == 0 else n, fontsize=8)
    fig.suptitle("front view, time left to right; left limbs blue, right red; grey line: the floor", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
