"""`animgan card OUT`: the data set card, Markdown with PNG plots, for people to read before training."""

from __future__ import annotations

import html
import json
import re
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa

from animgan.core.files import atomic_write_text
from animgan.schemas import manifest as mf

CARD_DIR = "card"


# Markdown's own marks that would make a user's text a link, emphasis, code or a table cell's end
_MARKS = str.maketrans({c: "\\" + c for c in "\\`*_[]|"})


def _md(text: object) -> str:
    """A user's text (a label, style, data set or file name, a reason) as literal Markdown text:
    HTML-escaped (a label `<img src=x onerror=...>` is shown, never run, where the card is
    rendered), Markdown's marks and a table's `|` backslash-escaped, and a line break kept
    inside its cell or line (`<br>`)."""
    s = html.escape(str(text), quote=False).translate(_MARKS)
    return s.replace("\r\n", "<br>").replace("\n", "<br>").replace("\r", "<br>")


def _code(text: str) -> str:
    """`text` as a Markdown code span (literal: no HTML or marks inside one), fenced by more
    backticks than any run in it, on one line."""
    text = " ".join(str(text).splitlines())
    fence = "`" * (max(map(len, re.findall(r"`+", text)), default=0) + 1)
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def _table(rows: list[list], header: list[str]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(_md(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _hours(frames: int, fps: float = 5.0) -> str:
    return f"{frames / fps / 3600:.3f}"


def _stage_tables(out: Path) -> dict[str, pa.Table | mf.ManifestError]:
    """Shard sets written by later stages (augmented, negatives), if present."""
    found: dict[str, pa.Table | mf.ManifestError] = {}
    for name in ("augmented", "negatives"):
        folder = out / name
        if (folder / mf.MANIFEST).is_file():
            try:
                found[name] = mf.read_stage_table(
                    out, folder, columns=["seq_id", "kind", "operator", "split", "n_frames", "label", "derived_from"]
                )
            except mf.ManifestError as e:
                found[name] = e
    return found


def write_card(out: Path) -> Path:
    """Write OUT/card/README.md and its plots; returns the Markdown path.  `out` is a staging
    generation, or a built OUT: then under its lock, into a new generation."""
    from animgan.pipeline import outdir, outlock

    if outdir.is_build_folder(Path(out)):
        with outlock.hold(Path(out)), outdir.updating(Path(out)) as gen:
            rel = write_card(gen).relative_to(gen)
        return mf.snapshot(out) / rel
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    folder = out / CARD_DIR
    folder.mkdir(parents=True, exist_ok=True)
    m = mf.load(out)
    t = mf.read_table(out, columns=["source", "dataset", "label", "style", "split", "n_frames", "kind", "source_path"])
    d = t.to_pydict()
    report = json.loads((out / mf.REPORT).read_text()) if (out / mf.REPORT).is_file() else {}
    lines = [
        f"# Data set card: {_code(out.parent.parent.name if out.parent.name == mf.GENERATIONS else out.name)}",
        "",
        f"Schema version {m['schema_version']}; {t.num_rows} clips in {len(m['shards'])} shard(s); "
        f"{sum(d['n_frames'])} frames at 5 fps = {_hours(sum(d['n_frames']))} hours. "
        f"Inputs: {m['totals']['inputs']} ({m['totals']['ok']} used, {m['totals']['failed']} refused, "
        f"{m['totals'].get('ignored_files', 0)} files no adapter reads).",
        "",
    ]

    # per source and dataset
    agg: dict[tuple, list[int]] = defaultdict(lambda: [0, 0])
    for s, ds, n in zip(d["source"], d["dataset"], d["n_frames"]):
        agg[(s, ds)][0] += 1
        agg[(s, ds)][1] += n
    lines += [
        "## Clips per source",
        "",
        _table(
            [[s, ds, c, f, _hours(f)] for (s, ds), (c, f) in sorted(agg.items())],
            ["source", "dataset", "clips", "frames", "hours"],
        ),
        "",
    ]
    # per label
    lab: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for label, n in zip(d["label"], d["n_frames"]):
        key = label if label is not None else "(none)"
        lab[key][0] += 1
        lab[key][1] += n
    top = sorted(lab.items(), key=lambda kv: -kv[1][0])
    lines += [
        "## Clips per label",
        "",
        _table([[k, c, f, _hours(f)] for k, (c, f) in top[:40]], ["label", "clips", "frames", "hours"]),
    ]
    if len(top) > 40:
        lines.append(f"\n... and {len(top) - 40} more labels.")
    styles = Counter(s for s in d["style"] if s)
    if styles:
        lines += ["", "Styles: " + ", ".join(f"{_md(k)} ({v})" for k, v in sorted(styles.items()))]
    lines += [
        "",
        "## Splits",
        "",
        _table([[k, v] for k, v in sorted(Counter(d["split"]).items())], ["split", "clips"]),
        "",
    ]

    # duration histogram
    fig, ax = plt.subplots(figsize=(6, 3))
    secs = np.array(d["n_frames"]) / 5.0
    ax.hist(secs, bins=min(30, max(5, len(secs) // 3)), color="#4477aa")
    ax.set_xlabel("clip duration (s)")
    ax.set_ylabel("clips")
    ax.set_title("Clip durations (at most 60 s = 300 frames)")
    fig.tight_layout()
    fig.savefig(folder / "durations.png", dpi=110)
    plt.close(fig)
    lines += ["## Durations", "", "![clip durations](durations.png)", ""]

    # stages
    stages = _stage_tables(out)
    lines += ["## What each stage added", ""]
    rows = [["ingest (real)", t.num_rows, sum(d["n_frames"]), "-"]]
    for name, st in stages.items():
        if isinstance(st, Exception):
            rows.append([name, "unreadable", str(st), "-"])
            continue
        ops = Counter(st.column("operator").to_pylist())
        rows.append(
            [
                name,
                st.num_rows,
                sum(st.column("n_frames").to_pylist()),
                ", ".join(f"{k} {v}" for k, v in sorted(ops.items())),
            ]
        )
    lines += [_table(rows, ["stage", "clips", "frames", "operators"]), ""]
    balance = out / "augmented" / "balance.json"
    if balance.is_file():
        b = json.loads(balance.read_text())
        rows = [
            [name, b.get(f"{key}_before"), b.get(f"{key}_after")]
            for name, key in (
                ("cluster-size entropy (1 = even)", "entropy"),
                ("smallest / largest cluster", "min_max_ratio"),
                ("label entropy", "label_entropy"),
            )
        ]
        lines += [
            "### Cluster balance before and after augmentation",
            "",
            f"{b.get('n_real_train')} real train clips, {b.get('n_augmented')} augmented, "
            f"k = {b.get('k')} clusters at the end (fitted on real + augmented).",
            "",
            _table(rows, ["measure", "before (real)", "after (real + augmented)"]),
            "",
        ]
        before, after = b.get("sizes_before"), b.get("sizes_after")
        if before and after:
            fig, ax = plt.subplots(figsize=(6, 3))
            k = np.arange(len(before))
            ax.bar(k - 0.2, before, 0.4, label="real")
            ax.bar(k + 0.2, after, 0.4, label="real + augmented")
            ax.set_xlabel("cluster")
            ax.set_ylabel("clips")
            ax.legend()
            fig.tight_layout()
            fig.savefig(folder / "balance.png", dpi=110)
            plt.close(fig)
            lines += ["![cluster balance](balance.png)", ""]
    emb = out / "embedding" / "stage.json"
    if emb.is_file():
        r = json.loads(emb.read_text()).get("report", {})
        if r:
            lines += [
                "### Pose embedding",
                "",
                f"Sparse autoencoder, 84 -> {r['config']['code_dim']}: trained on {r['train_poses']} poses; "
                f"val reconstruction error {r['val_angle_error_deg']:.2f} deg mean per joint "
                f"(p90 {r['val_angle_error_p90_deg']:.2f}); {100 * r['code_zero_fraction']:.0f}% of code entries "
                f"are exactly zero ({r['code_active_per_pose']:.1f} active per pose).",
                "",
            ]
    mj = out / "main_joints" / "stage.json"
    if mj.is_file():
        r = json.loads(mj.read_text())
        rep = r.get("report", {})
        lines += [
            "### Main joints (ST-NBNN)",
            "",
            f"Learned on the `{rep.get('label_field')}` labels of {rep.get('n_train')} train clips; accuracy on "
            f"{rep.get('n_eval')} val/test clips: ST-NBNN {rep.get('acc_stnbnn', float('nan')):.3f}, NBNN "
            f"{rep.get('acc_nbnn', float('nan')):.3f}, 1-NN baseline {rep.get('acc_1nn', float('nan')):.3f} "
            f"(majority class {rep.get('majority_rate', float('nan')):.3f}).",
            "",
        ]
        per = rep.get("main_joints_per_class", {})
        if per:
            lines += [_table([[k, ", ".join(v)] for k, v in sorted(per.items())[:30]], ["class", "main joints"]), ""]

    # refusals
    failures = report.get("failures", [])
    lines += ["## Refused inputs", ""]
    if failures:
        reasons = Counter(f["reason"].split(": ", 1)[-1][:90] for f in failures)
        lines += [
            _table([[v, k] for k, v in reasons.most_common(30)], ["files", "reason"]),
            "",
            "Every refused file, with its full reason, is in `report.json`.",
            "",
        ]
    else:
        lines += ["None.", ""]
    path = folder / "README.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
