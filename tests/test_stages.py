"""The stages after ingest, end to end on the sample corpus: embedding, augmentation, negatives,
card; deterministic, resumable, with provenance back to real clips."""

import json

import pytest

from animgan.cli import main
from animgan.pipeline.build import build
from animgan.pipeline.card import write_card
from animgan.pipeline.stages import StageSettings, run_stages
from animgan.schemas import manifest as mf
from animgan.schemas.shards import validate_table


@pytest.fixture(scope="module")
def built(sample_corpus, tmp_path_factory):
    out = tmp_path_factory.mktemp("staged")
    build([sample_corpus / "bvh"], out, progress=False, workers=2)
    res = run_stages(out, StageSettings(embedding_epochs=15), progress=False)
    return out, res


def test_every_stage_ran_and_validates(built):
    out, res = built
    assert {k: v["status"] for k, v in res.items()} == {
        "embedding": "ok",
        "augment": "ok",
        "negatives": "ok",
        "main_joints": "ok",
    }
    emb = res["embedding"]["report"]
    assert emb["val_angle_error_deg"] < 20 and emb["code_zero_fraction"] > 0.3
    real = mf.read_table(out)
    ids = set(real.column("seq_id").to_pylist())
    train_ids = {r["seq_id"] for r in real.select(["seq_id", "split"]).to_pylist() if r["split"] == "train"}
    for name, kind in (("augmented", "augmented"), ("negatives", "negative")):
        t = mf.read_table(out / name)
        assert t.num_rows > 0 and validate_table(t) == []
        for r in t.select(["kind", "derived_from", "operator", "split", "seq_id"]).to_pylist():
            assert r["kind"] == kind and r["operator"] and r["derived_from"]
            assert set(r["derived_from"]) <= ids  # provenance links to real parents
            assert r["seq_id"] not in ids
            if kind == "augmented":
                assert r["split"] == "train" and set(r["derived_from"]) <= train_ids  # no leak into val/test
    b = json.loads((mf.snapshot(out) / "augmented" / "balance.json").read_text())
    assert b["entropy_after"] >= b["entropy_before"]


def test_main_joints_cover_every_training_clip(built):
    import pyarrow.feather as feather

    from animgan.pipeline.stages import MAIN_JOINTS_FILE, read_main_joints

    out, res = built
    mj = feather.read_table(mf.snapshot(out) / MAIN_JOINTS_FILE)  # Arrow IPC: out of a *.parquet glob's way
    assert read_main_joints(out).equals(mj)
    real = set(mf.read_table(out).column("seq_id").to_pylist())
    aug = set(mf.read_table(mf.snapshot(out) / "augmented").column("seq_id").to_pylist())
    assert set(mj.column("seq_id").to_pylist()) == real | aug
    w = mj.column("joint_weights").to_pylist()
    assert all(abs(sum(x) - 1) < 1e-3 or sum(x) == 0 for x in w)
    assert res["main_joints"]["report"]["acc_stnbnn"] > 1.0 / 6


def test_stages_are_deterministic_and_resume(built, tmp_path, sample_corpus):
    out, _ = built
    before = {
        n: json.loads((mf.snapshot(out) / n / "stage.json").read_text())["key"]
        for n in ("embedding", "augmented", "negatives", "main_joints")
    }
    shards = {n: [s["sha256"] for s in mf.load(out / n)["shards"]] for n in ("augmented", "negatives")}
    res = run_stages(out, StageSettings(embedding_epochs=15), progress=False)  # unchanged: a no-op
    assert all(r["status"] == "ok" and r["seconds"] < 5 for r in res.values())
    assert {n: [s["sha256"] for s in mf.load(out / n)["shards"]] for n in ("augmented", "negatives")} == shards
    assert {n: json.loads((mf.snapshot(out) / n / "stage.json").read_text())["key"] for n in before} == before
    # a second data set built from the same inputs gets identical stage output
    other = tmp_path / "other"
    build([sample_corpus / "bvh"], other, progress=False, workers=1)
    run_stages(other, StageSettings(embedding_epochs=15), progress=False)
    assert {n: [s["sha256"] for s in mf.load(other / n)["shards"]] for n in ("augmented", "negatives")} == shards


def test_card_and_cli_validate(built):
    out, _ = built
    card = write_card(out)
    text = card.read_text()
    for needle in (
        "Clips per source",
        "Clips per label",
        "What each stage added",
        "Refused inputs",
        "Cluster balance",
        "Pose embedding",
        "durations.png",
    ):
        assert needle in text
    assert (card.parent / "durations.png").stat().st_size > 1000
    assert main(["validate", str(out)]) == 0
