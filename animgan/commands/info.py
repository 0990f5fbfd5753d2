"""`animgan info`: summarise a built data set."""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from animgan.commands import existing_folder

NO_VALUE = "(none)"  # a clip without a label or style


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out")
    p.add_argument("--json", action="store_true")


def run(a: argparse.Namespace) -> int:
    from animgan.schemas import manifest as mf

    existing_folder(a.out, "data set folder")
    out = mf.snapshot(Path(a.out))
    m = mf.load(out)
    t = mf.read_table(out, columns=["dataset", "split", "kind", "n_frames", "label", "style", "source"])
    d = t.to_pydict()
    frames = sum(d["n_frames"])
    info = {
        "schema_version": m["schema_version"],
        "shards": len(m["shards"]),
        "clips": t.num_rows,
        "fps": mf.rate(m)[0],
        "max_frames": mf.rate(m)[1],
        "frames": frames,
        "hours": round(frames / mf.rate(m)[0] / 3600, 3),
        "by_source": dict(Counter(d["source"])),
        "by_dataset": dict(Counter(d["dataset"])),
        "by_split": dict(Counter(d["split"])),
        "by_kind": dict(Counter(d["kind"])),
        "labels": len(set(x for x in d["label"] if x)),
        "inputs": m.get("totals", {}),
        "label_map": mf.label_map(m),
    }
    real = [i for i, k in enumerate(d["kind"]) if k == "real"]
    info["labels_by_split"] = _per_split([d["label"][i] for i in real], [d["split"][i] for i in real])
    info["styles_by_split"] = _per_split([d["style"][i] for i in real], [d["split"][i] for i in real])
    info["derived_by_split"] = _derived(out)
    if a.json:
        print(json.dumps(info, indent=2))
    else:
        _print(info)
    return 0


def _per_split(values: list, splits: list[str]) -> dict[str, dict[str, int]]:
    """value -> split -> clips, values sorted; every split named, so columns line up."""
    from animgan.data import SPLITS

    counts = Counter(zip((v or NO_VALUE for v in values), splits))
    return {v: {s: counts[v, s] for s in SPLITS} for v in sorted({v for v, _ in counts})}


def _derived(out: Path) -> dict[str, dict[str, int]]:
    """Augmented and negative clips per split, from the stage sets that were built: counted apart,
    since they are made from the real clips and would inflate every label's count."""
    from animgan.data import SPLITS, STAGE_DIRS
    from animgan.schemas import manifest as mf

    derived = {}
    for kind, sub in STAGE_DIRS.items():
        if (out / sub / mf.MANIFEST).is_file():
            splits = Counter(mf.read_stage_table(out, out / sub, columns=["split"]).column("split").to_pylist())
            derived[kind] = {s: splits[s] for s in SPLITS}
    return derived


def _label_map_line(rec: dict | None) -> str:
    """The renames of the build's --label-map, in one line (the counts are the clips renamed)."""
    if not rec:
        return NO_VALUE
    renamed = rec.get("renamed") or {}
    pairs = [
        f"{f} {old} -> {new} ({renamed.get(f, {}).get(old, 0)})"
        for f in ("label", "style")
        for old, new in (rec.get(f) or {}).items()
    ]
    return f"{rec.get('path')} (sha256 {str(rec.get('sha256'))[:12]}): " + "; ".join(pairs)


def _print(info: dict) -> None:
    from animgan.data import SPLITS

    tables = {"labels_by_split": "label", "styles_by_split": "style", "derived_by_split": "kind"}
    for k, v in info.items():
        if k == "label_map":
            print(f"{k:>15}: {_label_map_line(v)}")
        elif k not in tables:
            print(f"{k:>15}: {v}")
    for key, what in tables.items():
        rows = info[key]
        if not rows:
            continue
        clips = "derived clips" if key == "derived_by_split" else "real clips"
        width = max(15, *(len(name) for name in rows))
        print(f"\n{clips} by {what}:")
        print(f"  {'':<{width}} " + "   ".join(f"{s:>5}" for s in SPLITS))
        for name, per in rows.items():
            print(f"  {name:<{width}} " + "   ".join(f"{per[s]:>5}" for s in SPLITS))
