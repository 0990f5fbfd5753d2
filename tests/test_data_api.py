"""`animgan.data`: one-line loading of a built folder (`load`, `ClipDataset`, `pad_collate`, `fps`,
`skeleton`), on a real build of the sample corpus with its stages, and the README's loading
snippets run as written."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest

import animgan.data as ad
from animgan.pipeline.build import build
from animgan.pipeline.stages import StageSettings, run_stages
from animgan.schemas import manifest as mf
from animgan.schemas.shards import KINDS, SCHEMA, SPLITS, frames_array

REPO = Path(__file__).resolve().parents[1]
META = [c for c in SCHEMA.names if c not in ("rotations", "root_position", "joint_positions")]


@pytest.fixture(scope="module")
def built(sample_corpus, tmp_path_factory):
    """Every format of the sample corpus (near-duplicates kept, so several sources), with the
    embedding, augmentation and negatives stages (small embedding: only the stage sets matter)."""
    out = tmp_path_factory.mktemp("data_api") / "out"
    build([sample_corpus], out, progress=False, workers=2, keep_duplicates=True)
    res = run_stages(
        out,
        StageSettings(embedding_epochs=3, embedding_poses=5000),
        progress=False,
        only=["embedding", "augment", "negatives"],
    )
    assert {k: v["status"] for k, v in res.items()} == {"embedding": "ok", "augment": "ok", "negatives": "ok"}
    return out


@pytest.fixture(scope="module")
def reference(built):
    """The non-frame columns of every set, read without animgan.data (pandas)."""
    import pandas as pd

    parts = [mf.read_table(built, columns=META).to_pandas()]
    for sub in ("augmented", "negatives"):
        parts.append(mf.read_stage_table(built, built / sub, columns=META).to_pandas())
    df = pd.concat(parts, ignore_index=True)
    assert df.seq_id.is_unique and set(df.kind) == set(KINDS) and df.source.nunique() > 2
    return df


def _ids(table: pa.Table) -> list[str]:
    return sorted(table.column("seq_id").to_pylist())


def test_splits_are_disjoint_and_their_union_is_the_ingest_set(built, reference):
    ingest = _ids(mf.read_table(built, columns=["seq_id"]))
    by_split = {s: ad.load(built, split=s) for s in SPLITS}
    for s, t in by_split.items():
        assert (
            t.num_rows > 0
            and set(t.column("split").to_pylist()) == {s}
            and set(t.column("kind").to_pylist()) == {"real"}
        )
        assert t.schema.names == SCHEMA.names  # provenance columns stay
    ids = {s: set(_ids(t)) for s, t in by_split.items()}
    assert not (ids["train"] & ids["val"] or ids["train"] & ids["test"] or ids["val"] & ids["test"])
    assert sorted(ids["train"] | ids["val"] | ids["test"]) == ingest == _ids(ad.load(built))
    assert _ids(ad.load(built, split=["val", "test"])) == sorted(ids["val"] | ids["test"])
    assert len(ingest) == (reference.kind == "real").sum()


def test_kinds_read_the_stage_sets(built, reference):
    aug = ad.load(built, kinds=("augmented",))
    assert aug.num_rows > 0 and set(aug.column("kind").to_pylist()) == {"augmented"}
    assert _ids(aug) == _ids(mf.read_stage_table(built, mf.snapshot(built) / "augmented", columns=["seq_id"]))
    real = set(_ids(ad.load(built)))
    assert all(d and d[0] in real for d in aug.column("derived_from").to_pylist())  # lineage kept
    neg = ad.load(built, kinds="negative", columns=["seq_id", "kind", "operator"])
    assert neg.column_names == ["seq_id", "kind", "operator"] and set(neg.column("kind").to_pylist()) == {"negative"}
    everything = ad.load(built, kinds=None)
    assert _ids(everything) == _ids(ad.load(built, kinds=KINDS)) == sorted(reference.seq_id)
    assert _ids(ad.load(built, split="train", kinds=("real", "augmented"))) == sorted(
        reference.seq_id[(reference.split == "train") & reference.kind.isin(["real", "augmented"])]
    )


@pytest.mark.parametrize(
    "split, kinds, where, ref",
    [
        (
            None,
            ("real",),
            {"source": "bvh", "label": ["walk", "run"]},
            lambda d: (d.kind == "real") & (d.source == "bvh") & d.label.isin(["walk", "run"]),
        ),
        (
            "train",
            None,
            {"dataset": "animgan-sample", "style": ["tired", "energetic"]},
            lambda d: (d.split == "train") & (d.dataset == "animgan-sample") & d["style"].isin(["tired", "energetic"]),
        ),
        (None, None, {"style": None}, lambda d: d["style"].isna()),
        (
            None,
            None,
            {"text": ["jump", "walk"]},
            lambda d: d.text.map(lambda t: bool({"jump", "walk"} & set(t))),
        ),  # any item
        (
            ["val", "test"],
            ("real",),
            {"source": ["ntu", "mmm", "vicon"], "n_frames": list(range(40, 300))},
            lambda d: (
                d.split.isin(["val", "test"])
                & (d.kind == "real")
                & d.source.isin(["ntu", "mmm", "vicon"])
                & (d.n_frames >= 40)
            ),
        ),
        (
            None,
            ("augmented", "negative"),
            {"operator": ["mirror", "bounce"]},
            lambda d: d.operator.isin(["mirror", "bounce"]),
        ),
    ],
)
def test_where_matches_a_pandas_reference(built, reference, split, kinds, where, ref):
    got = ad.load(built, split=split, kinds=kinds, where=where)
    want = sorted(reference.seq_id[ref(reference)])
    assert want, "the case selects nothing: it would not test the filter"
    assert _ids(got) == want
    assert 0 < len(want) < len(reference)


def test_unknown_names_raise_value_error_naming_the_valid_ones(built):
    for kwargs, valid in [
        ({"where": {"lable": "walk"}}, "label"),
        ({"columns": ["seq_id", "labels"]}, "label"),
        ({"split": "training"}, "train, val, test"),
        ({"kinds": ("real", "fake")}, "negative"),
        ({"where": {"rotations": 1.0}}, "source"),
        ({"where": {"n_frames": "long"}}, "int32"),
    ]:
        with pytest.raises(ValueError, match=valid):
            ad.load(built, **kwargs)
    with pytest.raises(ValueError, match="joint_positions"):
        ad.ClipDataset(built, features=("rotations", "velocity"))
    with pytest.raises(ValueError, match="source"):
        ad.ClipDataset(built, where={"sauce": "bvh"})


def test_a_tampered_shard_raises_the_manifest_error(built, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(built, out)
    assert ad.load(out).num_rows == ad.load(built).num_rows
    shard = mf.snapshot(out) / mf.load(out)["shards"][0]["path"]
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    for call in (
        lambda: ad.load(out),
        lambda: ad.load(out, split="val", columns=["seq_id"]),
        lambda: ad.ClipDataset(out),
    ):
        with pytest.raises(mf.ManifestError, match="SHA-256"):
            call()
    # a stage set's shard too; the real clips of an intact copy still load
    out2 = tmp_path / "copy2"
    shutil.copytree(built, out2)
    aug = mf.snapshot(out2) / "augmented" / mf.load(mf.snapshot(out2) / "augmented")["shards"][0]["path"]
    aug.write_bytes(aug.read_bytes()[:-1] + bytes([aug.read_bytes()[-1] ^ 1]))
    with pytest.raises(mf.ManifestError, match="SHA-256"):
        ad.load(out2, kinds=("augmented",))
    assert ad.load(out2).num_rows > 0


def test_a_stale_stage_set_is_refused(built, tmp_path):
    out = tmp_path / "stale"
    shutil.copytree(built, out)
    m = json.loads((mf.snapshot(out) / "negatives" / mf.MANIFEST).read_text())
    m["ingest"] = "0" * 64  # made from other ingest shards
    (mf.snapshot(out) / "negatives" / mf.MANIFEST).write_text(json.dumps(m))
    for kinds in (("negative",), None):
        with pytest.raises(mf.ManifestError, match="stale"):
            ad.load(out, kinds=kinds)
    assert ad.load(out, kinds=("real", "augmented")).num_rows > 0
    shutil.rmtree(mf.snapshot(out) / "augmented")  # asked for, not built
    with pytest.raises(mf.ManifestError, match="augmented"):
        ad.load(out, kinds="augmented")


def test_pad_collate_over_the_test_split_masks_the_real_frames(built):
    import torch
    from torch.utils.data import DataLoader, Dataset

    ds = ad.ClipDataset(built, split="test", features=("rotations", "root_position", "joint_positions"))
    assert isinstance(ds, Dataset) and ds.collate is ad.pad_collate
    ref = ad.load(built, split="test")
    row = {s: r for r, s in enumerate(ref.column("seq_id").to_pylist())}
    n_frames = ref.column("n_frames").to_pylist()
    assert len(ds) == ref.num_rows > 4
    item = ds[0]  # an item is tensors, a copy: changing it leaves the data set as it was
    assert isinstance(item["rotations"], torch.Tensor) and item["rotations"].dtype == torch.float32
    assert item["rotations"].shape == (item["length"], 21, 4) and item["label"].dtype == torch.int64
    item["rotations"].zero_()
    assert ds[0]["rotations"].abs().sum() > 0
    seen, padded = [], 0
    for batch in DataLoader(ds, batch_size=4, shuffle=False, collate_fn=ad.pad_collate):
        lengths, mask = batch["lengths"].numpy(), batch["mask"]
        b, t = mask.shape
        assert mask.dtype == torch.bool and t == lengths.max()
        assert batch["rotations"].shape == (b, t, 21, 4) and batch["root_position"].shape == (b, t, 3)
        assert batch["joint_positions"].shape == (b, t, 21, 3)
        assert mask.sum(1).tolist() == lengths.tolist() == [n_frames[row[s]] for s in batch["seq_id"]]
        for k, (sid, n) in enumerate(zip(batch["seq_id"], lengths)):
            assert mask[k, :n].all() and not mask[k, n:].any()
            rot = batch["rotations"][k].numpy()
            assert np.array_equal(rot[:n], frames_array(ref.column("rotations"), row[sid], 84).reshape(-1, 21, 4))
            assert np.array_equal(
                batch["root_position"][k, :n].numpy(), frames_array(ref.column("root_position"), row[sid], 3)
            )
            for name in ("rotations", "root_position", "joint_positions"):
                assert not batch[name][k, n:].any()  # padding is zeros, past the clip's end only
            padded += int(t - n)
        seen += batch["seq_id"]
    assert sorted(seen) == _ids(ref) and padded > 0


def test_label_indices_agree_with_the_vocabulary(built, reference):
    import torch

    def name(ds, index):  # the label an index stands for; None for the ignore index
        return ds.vocab[index] if index != ad.IGNORE_INDEX else None

    names = sorted(set(reference.label.dropna()))
    full = ad.ClipDataset(built, kinds=KINDS)
    assert full.vocab == names and len(full) == len(reference)
    label_of = {k: (v if isinstance(v, str) else None) for k, v in zip(reference.seq_id, reference.label)}
    for i in range(len(full)):
        item = full[i]
        assert name(full, item["label"]) == label_of[item["seq_id"]]
        assert item["rotations"].shape == (item["length"], 21, 4)
    # every split indexes alike (a label absent from one split keeps its index)
    real_names = sorted(set(reference.label[reference.kind == "real"].dropna()))
    for split in SPLITS:
        ds = ad.ClipDataset(built, split=split)
        assert ds.vocab == real_names
        assert [name(ds, ds[i]["label"]) for i in range(len(ds))] == [label_of[s] for s in ds.seq_ids]
    # a missing label is no class at all: torch's ignore index, in no vocabulary
    table = ad.load(built)
    unlabelled = pa.array(np.arange(table.num_rows) < 3)
    table = table.set_column(
        table.schema.get_field_index("label"),
        "label",
        pc.if_else(unlabelled, pa.scalar(None, pa.string()), table.column("label")),
    )
    ds = ad.ClipDataset(table)
    assert ad.NO_LABEL not in ds.vocab and ds.vocab == sorted(ds.vocab)
    assert ds.labels[:3].tolist() == [ad.IGNORE_INDEX] * 3 and (ds.labels[3:] >= 0).all()
    assert ds[0]["label"] == -100 == torch.nn.CrossEntropyLoss().ignore_index
    with pytest.raises(ValueError, match="is not a label"):
        ad.ClipDataset(table, vocab=[*ds.vocab, ad.NO_LABEL])
    with pytest.raises(ValueError, match="not in the vocabulary"):
        ad.ClipDataset(table, vocab=ds.vocab[1:])


def test_max_frames_serves_the_first_frames(built):
    whole = ad.ClipDataset(built, split="train")
    cut = ad.ClipDataset(built, split="train", max_frames=40)
    assert cut.lengths.max() == 40 and whole.lengths.max() > 40
    for i in range(len(cut)):
        a, b = whole[i], cut[i]
        assert b["length"] == min(a["length"], 40) and np.array_equal(b["rotations"], a["rotations"][:40])
    batch = ad.pad_collate([cut[i] for i in range(len(cut))])
    assert batch["mask"].shape[1] == 40


def test_fps_and_skeleton_come_from_the_manifest(built):
    m = json.loads((mf.snapshot(built) / mf.MANIFEST).read_text())
    assert ad.fps(built) == m["settings"]["fps"] == 5.0
    skel = ad.skeleton(built)
    assert skel == m["skeleton"] and len(skel["joints"]) == len(skel["parents"]) == 21


def test_load_needs_no_torch(built):
    code = (
        f"import sys, animgan.data as ad; t = ad.load({str(built)!r}, split='test'); "
        "assert t.num_rows > 0; assert 'torch' not in sys.modules, 'torch imported'"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr


def _readme_snippets(out) -> list[str]:
    """The lines of the README's loading snippet, with OUT the built folder."""
    text = (REPO / "README.md").read_text()
    section = text[text.index("## Load a build in your own tools") :]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    return [line.replace('"OUT', f'"{out}').replace("'OUT", f"'{out}") for line in code.splitlines() if line.strip()]


def test_polars_snippet_counts_each_clip_once(built, reference):
    pl = pytest.importorskip("polars")
    (line,) = [s for s in _readme_snippets(built) if s.startswith("import polars")]
    ns: dict = {"snap": mf.snapshot(built)}
    exec(line, ns)
    per_kind = {r["kind"]: r for r in ns["per_kind"].to_dicts()}
    assert (built / ".parts").is_dir()  # the build's cache is beside the shards, not counted
    assert set(per_kind) == set(KINDS)
    for kind, r in per_kind.items():
        assert r["len"] == r["seq_id"] == (reference.kind == kind).sum()
    n, distinct = (
        pl.scan_parquet(f"{mf.snapshot(built)}/**/*.parquet")
        .select(pl.len(), pl.col("seq_id").n_unique())
        .collect()
        .row(0)
    )
    assert n == distinct == len(reference)


def test_readme_snippets_run_on_a_build(built, reference, tmp_path, monkeypatch):
    for module in ("pandas", "polars", "duckdb", "datasets", "torch"):
        pytest.importorskip(module)
    import datasets

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", tmp_path / "hf")
    lines = _readme_snippets(built)
    assert [s.split()[1].rstrip(";") for s in lines] == [
        "animgan.data",
        "animgan.data",
        "pandas",
        "polars",
        "duckdb",
        "datasets",
        "torch.utils.data",
    ]
    ns: dict = {}
    exec("\n".join(lines), ns)
    real = reference[reference.kind == "real"]
    assert _ids(ns["clips"]) == sorted(real.seq_id[(real.split == "train") & real.label.isin(["walk", "run"])])
    assert sorted(ns["train"].seq_id) == sorted(real.seq_id[real.split == "train"])
    assert sum(r["len"] for r in ns["per_kind"].to_dicts()) == len(reference)
    assert sum(n for _, n in ns["per_label"]) == len(real)  # the real clips: augmented and negatives apart
    assert {s: d.num_rows for s, d in ns["ds"].items()} == real.split.value_counts().to_dict()
    batch = ns["batch"]
    assert batch["rotations"].shape[0] == batch["mask"].shape[0] == 8
    assert batch["mask"].sum(1).tolist() == batch["lengths"].tolist()
