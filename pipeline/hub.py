"""OUT/README.md: the built folder as a Hugging Face data set (`datasets.load_dataset(OUT)`).

Each generation has its own card (paths relative to it, so `load_dataset` of a generation's
folder reads that generation); OUT/README.md is the current generation's card with its paths
prefixed by the generation's folder (pipeline.outdir writes it when it publishes), so
`load_dataset(OUT)` reads one whole generation, never a mix, whatever a build does meanwhile.

The YAML header's `configs` name the files of each config and split: `default` is the real clips
with their train/val/test splits (each ingest shard holds one split, see build.assemble), and
`augmented` and `negatives` the stage outputs when they are there and fresh.  Only files are
listed, so a split with no clips is left out rather than pointing at nothing.  The card with
plots stays in OUT/card/README.md (`animgan card`).
"""

from __future__ import annotations

from pathlib import Path

from animgan.core.files import atomic_write_bytes
from animgan.schemas import manifest as mf

README = "README.md"
STAGE_CONFIGS = ("augmented", "negatives")


def _config(name: str, files: dict[str, list[str]]) -> list[str]:
    lines = [f"- config_name: {name}", "  data_files:"]
    for split, paths in files.items():
        lines += [f"  - split: {split}", "    path:"] + [f"    - {p}" for p in paths]
    return lines


def readme_text(out: Path, prefix: str = "") -> str:
    """The card of the generation in `out`; `prefix` goes before every path (OUT/README.md's:
    the generation's folder)."""
    out = Path(out)
    m = mf.load(out)
    by_split: dict[str, list[str]] = {}
    for s in m["shards"]:
        if s["rows"]:
            by_split.setdefault(s.get("split", "train"), []).append(prefix + s["path"])
    lines = ["---", "configs:"]
    lines += _config("default", {k: by_split[k] for k in ("train", "val", "test") if k in by_split} or {"train": []})
    staged = []
    for name in STAGE_CONFIGS:
        folder = out / name
        if (folder / mf.MANIFEST).is_file() and mf.stage_ingest(folder) == mf.ingest_id(m):
            paths = [f"{prefix}{name}/{s['path']}" for s in mf.load(folder)["shards"] if s["rows"]]
            if paths:
                lines += _config(name, {"train": paths})
                staged.append(name)
    sp = m.get("split", {})
    lines += [
        "---",
        "",
        "# animgan data set",
        "",
        f"{m.get('totals', {}).get('clips', '?')} canonical motion clips (21-joint skeleton, local unit "
        f"quaternions w, x, y, z; root position in metres; 5 fps; at most 300 frames), built by animgan "
        f"(schema {m.get('schema_version')}).",
        "",
        f"- Splits: by `{sp.get('rule', '?')}`, {sp.get('groups', '?')} groups of takes, clips per split "
        f"{sp.get('clips', {})}; no take, subject or near-duplicate set is in two splits.",
        "- Configs: `default` (real clips, train/val/test)" + "".join(f", `{n}`" for n in staged) + ".",
        "- The skeleton (joint names, parents, offsets, conventions) is in each shard's schema metadata "
        f"`animgan_skeleton` and in `{prefix}manifest.json`; provenance and failures in `{prefix}report.json`.",
        f"- The card with plots: `{prefix}card/README.md` (`animgan card OUT`).",
        "",
    ]
    return "\n".join(lines)


def write_readme(out: Path) -> Path:
    path = Path(out) / README
    text = readme_text(out)
    if not path.is_file() or path.read_text() != text:  # a no-op rebuild writes nothing
        atomic_write_bytes(path, text.encode())
    return path
