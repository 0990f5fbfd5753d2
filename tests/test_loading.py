"""A built folder loads in a researcher's own tools: a recursive *.parquet glob (DuckDB) finds each
clip once, and Hugging Face `datasets.load_dataset(OUT)` gives the splits and the stage configs."""

from __future__ import annotations

import json

import pytest

from animgan.pipeline.build import build
from animgan.pipeline.stages import StageSettings, run_stages
from animgan.schemas import manifest as mf


@pytest.fixture(scope="module")
def built(sample_corpus, tmp_path_factory):
    out = tmp_path_factory.mktemp("loading") / "out"
    build([sample_corpus / "bvh", sample_corpus / "ntu"], out, progress=False, workers=2)
    run_stages(out, StageSettings(), progress=False, only=["negatives"])
    real = mf.read_table(out, columns=["seq_id", "split"]).to_pydict()
    neg = mf.read_stage_table(out, mf.snapshot(out) / "negatives", columns=["seq_id"]).num_rows
    assert neg > 0 and (out / ".parts").is_dir()
    return out, real, neg


def test_a_recursive_glob_counts_every_clip_once(built):
    duckdb = pytest.importorskip("duckdb")
    out, real, neg = built
    out = mf.snapshot(out)  # one generation (the README's recipe)
    ((n, distinct),) = duckdb.sql(
        f"SELECT count(*), count(DISTINCT seq_id) FROM read_parquet('{out}/**/*.parquet')"
    ).fetchall()
    assert n == distinct == len(real["seq_id"]) + neg
    by_split = dict(
        duckdb.sql(f"SELECT split, count(*) FROM read_parquet('{out}/shards/*.parquet') GROUP BY split").fetchall()
    )
    assert by_split == {s: real["split"].count(s) for s in set(real["split"])}


def test_hugging_face_load_dataset_gives_the_splits_and_configs(built, tmp_path, monkeypatch):
    datasets = pytest.importorskip("datasets")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    out, real, neg = built
    ds = datasets.load_dataset(str(out), cache_dir=str(tmp_path / "hf"))
    assert set(ds) == set(real["split"]) == {"train", "val", "test"}
    for split, d in ds.items():
        assert d.num_rows == real["split"].count(split) and set(d["split"]) == {split}
    assert len(ds["train"][0]["rotations"][0]) == 84
    negatives = datasets.load_dataset(str(out), "negatives", cache_dir=str(tmp_path / "hf"))
    assert negatives["train"].num_rows == neg and set(negatives["train"]["kind"]) == {"negative"}
    m = json.loads((mf.snapshot(out) / mf.MANIFEST).read_text())
    assert all(s["path"].startswith(f"shards/{s['split']}-") for s in m["shards"])
