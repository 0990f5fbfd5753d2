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

Its `dataset_info` (one entry per config, keyed by `config_name`: an entry without one counts as
`default`, one naming no config is ignored) gives what `load_dataset` applies: the features
(`label` and `style` a ClassLabel over the sorted labels of every listed config, so an index
means the same class in each, a clip without one stays null; the frame columns Array2D
(None, width): the shards store a frame as one flat fixed-size list (rotations 84 = 21 x 4), which
datasets cannot cast to Array3D (None, 21, 4) since it never reshapes), the split sizes (checked
by load_dataset) and a description with the rate, the schema version and the skeleton as JSON.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import yaml

from animgan.core import skeleton as sk
from animgan.core.files import atomic_write_bytes
from animgan.schemas import manifest as mf
from animgan.schemas.shards import SCHEMA, SPLITS

README = "README.md"
STAGE_CONFIGS = ("augmented", "negatives")
CLASS_COLUMNS = ("label", "style")  # ClassLabel features: their vocabularies are the data set's
CONFIG_DOC = {
    "default": "the real clips, train/val/test",
    "augmented": "augmented clips made from the real train clips",
    "negatives": "negative clips, corrupted copies of real clips",
}
_HF_DTYPES = {"double": "float64", "float": "float32", "halffloat": "float16"}  # pyarrow's names -> datasets'


def _configs(out: Path, m: dict) -> dict[str, dict[str, list[dict]]]:
    """config -> split -> the shard records it reads (path relative to `out`), shards with rows
    only; `default` always (an empty train split when there are no clips)."""
    by_split: dict[str, list[dict]] = {}
    for s in m["shards"]:
        if s["rows"]:
            by_split.setdefault(s.get("split", "train"), []).append(s)
    configs = {"default": {k: by_split[k] for k in SPLITS if k in by_split} or {"train": []}}
    for name in STAGE_CONFIGS:
        folder = out / name
        if (folder / mf.MANIFEST).is_file() and mf.stage_ingest(folder) == mf.ingest_id(m):
            shards = [{**s, "path": f"{name}/{s['path']}"} for s in mf.load(folder)["shards"] if s["rows"]]
            if shards:
                configs[name] = {"train": shards}
    return configs


def vocabularies(out: Path, configs: dict[str, dict[str, list[dict]]], columns=CLASS_COLUMNS) -> dict[str, list[str]]:
    """Each column's sorted non-null values over every file the card lists: one ClassLabel for all
    configs, so an index is the same class in each (ClipDataset's vocabulary of the same clips; a
    missing label is in none).  Reads those columns only."""
    names: dict[str, set[str]] = {c: set() for c in columns}
    for splits in configs.values():
        for shards in splits.values():
            for s in shards:
                with pq.ParquetFile(out / s["path"]) as f:
                    table = f.read(columns=list(columns))
                for c in columns:
                    names[c].update(pc.unique(pc.drop_null(table.column(c))).to_pylist())
    return {c: sorted(v) for c, v in names.items()}


def _hf(t: pa.DataType) -> str:
    return _HF_DTYPES.get(str(t), str(t))


def _dtype(name: str, t: pa.DataType, vocab: dict[str, list[str]]) -> dict:
    """The card's feature entry (less its name) for a shard column of type `t`."""
    if name in vocab:
        return {"dtype": {"class_label": {"names": {str(k): v for k, v in enumerate(vocab[name])}}}}
    if pa.types.is_list(t) and pa.types.is_fixed_size_list(t.value_type):
        return {"dtype": {"array2_d": {"shape": [None, t.value_type.list_size], "dtype": _hf(t.value_type.value_type)}}}
    if pa.types.is_list(t) and not pa.types.is_nested(t.value_type):
        return {"list": _hf(t.value_type)}
    if pa.types.is_nested(t):
        raise TypeError(f"column {name}: no Hugging Face feature for the Arrow type {t}")
    return {"dtype": _hf(t)}


def features(vocab: dict[str, list[str]], schema: pa.Schema = SCHEMA) -> list[dict]:
    """The card's `features` of a shard schema, every column in order (load_dataset casts each
    file to them and refuses a column set that differs)."""
    return [{"name": f.name, **_dtype(f.name, f.type, vocab)} for f in schema]


def _description(m: dict, config: str) -> str:
    """DatasetInfo.description (load_dataset keeps it; ds.info.description): what the arrays
    mean, and the skeleton as JSON on the last line (`json.loads(description.splitlines()[-1])`)."""
    fps, max_frames = mf.rate(m)
    skeleton = mf.skeleton(m)
    return "\n".join(
        [
            f"animgan motion clips, config {config}: {CONFIG_DOC.get(config, config)}. Shard schema "
            f"{m.get('schema_version')}, {fps:g} fps, 1 to {max_frames} frames a clip.",
            f"rotations (T, {sk.N_JOINTS * 4}): reshape to (T, {sk.N_JOINTS}, 4), local unit quaternions w, x, y, z "
            f"in the joint order below; root_position (T, 3) metres; joint_positions (T, {sk.N_JOINTS * 3}): "
            f"(T, {sk.N_JOINTS}, 3) world positions, metres.",
            "label, style: ClassLabel indices, one vocabulary for every config; a clip without one is null.",
            "Skeleton (joints, parents with -1 the root, offsets_m, fps, conventions), JSON:",
            json.dumps(skeleton, separators=(",", ":")),
        ]
    )


def _split_info(split: str, shards: list[dict]) -> dict:
    """A split's size: load_dataset checks num_examples against the rows it reads; num_bytes is
    the shards' Parquet bytes (the manifest's), which datasets replaces by the Arrow size it writes."""
    return {
        "name": split,
        "num_bytes": sum(int(s.get("bytes") or 0) for s in shards),
        "num_examples": sum(s["rows"] for s in shards),
    }


def dataset_info(out: Path, m: dict, configs: dict[str, dict[str, list[dict]]]) -> list[dict]:
    """The card's `dataset_info`: a list with one entry per config, each naming its config."""
    feats = features(vocabularies(out, configs, [c for c in CLASS_COLUMNS if c in SCHEMA.names]))
    infos = []
    for name, splits in configs.items():
        info = {"config_name": name, "description": _description(m, name), "features": feats}
        sized = [_split_info(k, v) for k, v in splits.items() if v]
        infos.append({**info, "splits": sized} if sized else info)
    return infos


def _front_matter(out: Path, m: dict, configs: dict[str, dict[str, list[dict]]], prefix: str) -> list[str]:
    listed = [
        {
            "config_name": name,
            "data_files": [{"split": k, "path": [prefix + s["path"] for s in v]} for k, v in splits.items()],
        }
        for name, splits in configs.items()
    ]
    # PyYAML quotes what YAML would misread (a label `kick: "side" #2`, `No`, `.5`)
    front = yaml.safe_dump(
        {"configs": listed, "dataset_info": dataset_info(out, m, configs)},
        sort_keys=False,
        allow_unicode=True,
        width=1 << 16,
    )
    return ["---", *front.rstrip("\n").split("\n"), "---"]


def _body(m: dict, configs: dict, prefix: str) -> list[str]:
    sp = m.get("split", {})
    fps, max_frames = mf.rate(m)
    skeleton = mf.skeleton(m)
    joints = ", ".join(f"{j} ({p})" for j, p in zip(skeleton.get("joints", []), skeleton.get("parents", [])))
    return [
        "",
        "# animgan data set",
        "",
        f"{m.get('totals', {}).get('clips', '?')} canonical motion clips ({sk.N_JOINTS}-joint skeleton, local unit "
        f"quaternions w, x, y, z; root position in metres; {fps:g} fps; at most {max_frames} frames), built by "
        f"animgan (schema {m.get('schema_version')}).",
        "",
        f"- Splits: by `{sp.get('rule', '?')}`, {sp.get('groups', '?')} groups of takes, clips per split "
        f"{sp.get('clips', {})}; no take, subject or near-duplicate set is in two splits.",
        "- Configs: " + "; ".join(f"`{n}`: {CONFIG_DOC.get(n, n)}" for n in configs) + ".",
        f"- Features: `label` and `style` are ClassLabel (one sorted vocabulary for every config; null where a clip "
        f"has none); `rotations` is Array2D (None, {sk.N_JOINTS * 4}), each frame {sk.N_JOINTS} joints x (w, x, y, z): "
        f"`np.asarray(clip['rotations']).reshape(-1, {sk.N_JOINTS}, 4)`; `joint_positions` (None, "
        f"{sk.N_JOINTS * 3}) likewise x, y, z; `root_position` (None, 3).",
        f"- Joints (parent index): {joints}.",
        "- The whole skeleton (offsets, conventions) is the last line of `ds.info.description` as JSON, each "
        f"shard's schema metadata `animgan_skeleton` and `{prefix}manifest.json`'s `skeleton`; provenance and "
        f"failures in `{prefix}report.json`.",
        f"- The card with plots: `{prefix}card/README.md` (`animgan card OUT`).",
        "- Load with the folder's path (`datasets.load_dataset('OUT')`), not `'.'`: datasets names the data set "
        "after the path's last part and refuses an empty one.",
        "",
    ]


def readme_text(out: Path, prefix: str = "") -> str:
    """The card of the generation in `out`; `prefix` goes before every path (OUT/README.md's:
    the generation's folder)."""
    out = Path(out)
    m = mf.load(out)
    configs = _configs(out, m)
    return "\n".join(_front_matter(out, m, configs, prefix) + _body(m, configs, prefix))


def write_readme(out: Path) -> Path:
    path = Path(out) / README
    text = readme_text(out)
    if not path.is_file() or path.read_text() != text:  # a no-op rebuild writes nothing
        atomic_write_bytes(path, text.encode())
    return path
