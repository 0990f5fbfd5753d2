"""The Hugging Face card (pipeline.hub, issue 31): `datasets.load_dataset(OUT)` gives typed
features, ClassLabel `label` and `style` over the data set's sorted vocabulary (a clip without one
stays null), the frame columns as shaped arrays, the split sizes, and the rate, schema version and
skeleton in the info, for every config."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pytest

from animgan.pipeline import hub
from animgan.pipeline.build import build
from animgan.pipeline.sample_corpus import write_corpus
from animgan.pipeline.stages import StageSettings, run_stages
from animgan.schemas import manifest as mf
from animgan.schemas.shards import SCHEMA, SCHEMA_VERSION

ODD_LABEL = 'kick: "side" #2'  # YAML would read it as a mapping with a comment, unquoted
FRAMES = {"rotations": 84, "root_position": 3, "joint_positions": 63}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The BVH sample takes with two unlabelled, one without a style and one with a label YAML
    must quote; with the negatives stage (a second config)."""
    d = tmp_path_factory.mktemp("hub")
    write_corpus(d / "in", seed=0, formats=["bvh"])
    sidecars = sorted((d / "in" / "bvh").glob("*.labels.json"))
    for k, path in enumerate(sidecars[:4]):
        side = json.loads(path.read_text())
        if k < 2:
            del side["label"]
        elif k == 2:
            del side["style"]
        else:
            side["label"] = ODD_LABEL
        path.write_text(json.dumps(side))
    out = d / "out"
    build([d / "in" / "bvh"], out, progress=False, workers=1)
    run_stages(out, StageSettings(), progress=False, only=["negatives"])
    return out


def _rows(out, config: str) -> dict[str, dict]:
    """seq_id -> label and style, read with pyarrow alone."""
    snap = mf.snapshot(out)
    table = mf.read_table(snap) if config == "default" else mf.read_stage_table(snap, snap / config)
    return {r["seq_id"]: r for r in table.select(["seq_id", "label", "style"]).to_pylist()}


def _load(out, tmp_path, monkeypatch, config=None):
    datasets = pytest.importorskip("datasets")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    return datasets, datasets.load_dataset(str(out), config, cache_dir=str(tmp_path / "hf"))


def test_load_dataset_gives_class_labels_and_shaped_arrays(built, tmp_path, monkeypatch):
    datasets, ds = _load(built, tmp_path, monkeypatch)
    real, neg = _rows(built, "default"), _rows(built, "negatives")
    labels = sorted({r["label"] for r in [*real.values(), *neg.values()]} - {None})
    styles = sorted({r["style"] for r in [*real.values(), *neg.values()]} - {None})
    assert ODD_LABEL in labels and None in {r["label"] for r in real.values()}
    inferred = datasets.Features.from_arrow_schema(SCHEMA)
    for d in ds.values():
        f = d.features
        assert list(f) == SCHEMA.names
        assert f["label"] == datasets.ClassLabel(names=labels) and f["style"] == datasets.ClassLabel(names=styles)
        for name, width in FRAMES.items():
            assert f[name] == datasets.Array2D(shape=(None, width), dtype="float32")
        others = set(SCHEMA.names) - {"label", "style", *FRAMES}
        assert {c: f[c] for c in others} == {c: inferred[c] for c in others}  # the rest as the shards store it
        for row in d.select_columns(["seq_id", "label", "style"]):  # a missing label stays null, never a class
            want = real[row["seq_id"]]
            assert (None if row["label"] is None else f["label"].int2str(row["label"])) == want["label"]
            assert (None if row["style"] is None else f["style"].int2str(row["style"])) == want["style"]
        clip = d.with_format("numpy")[0]
        assert clip["rotations"].shape == (clip["n_frames"], 84) and clip["rotations"].dtype == np.float32
        quats = clip["rotations"].reshape(-1, 21, 4)  # joint-major, as the description says
        assert np.allclose(np.linalg.norm(quats, axis=-1), 1, atol=1e-3)
    assert {s: d.num_rows for s, d in ds.items()} == {
        s: sum(r["split"] == s for r in mf.read_table(built, columns=["split"]).to_pylist()) for s in ds
    }


def test_every_config_shares_the_vocabulary_and_has_the_skeleton_in_its_info(built, tmp_path, monkeypatch):
    _, ds = _load(built, tmp_path, monkeypatch)
    _, neg = _load(built, tmp_path, monkeypatch, "negatives")
    m = mf.load(built)
    assert neg["train"].features == ds["train"].features  # one index per class in every config
    assert [neg["train"].features["label"].int2str(i) if i is not None else None for i in neg["train"]["label"]] == [
        _rows(built, "negatives")[s]["label"] for s in neg["train"]["seq_id"]
    ]
    for config, d in (("default", ds["train"]), ("negatives", neg["train"])):
        info = d.info
        assert info.config_name == config
        assert f"config {config}" in info.description and f"schema {SCHEMA_VERSION}" in info.description
        assert "5 fps" in info.description and "(T, 21, 4)" in info.description
        skeleton = json.loads(info.description.splitlines()[-1])
        assert skeleton == m["skeleton"] and skeleton["fps"] == 5.0
        assert len(skeleton["joints"]) == len(skeleton["parents"]) == 21
        assert info.splits[d.split].num_examples == d.num_rows


def test_the_card_declares_one_dataset_info_per_config(built):
    yaml = pytest.importorskip("yaml")
    text = (built / hub.README).read_text()
    assert text.startswith("---\nconfigs:")
    front = yaml.safe_load(text.split("\n---\n")[0][4:])
    configs = [c["config_name"] for c in front["configs"]]
    assert configs == ["default", "negatives"]
    assert [i["config_name"] for i in front["dataset_info"]] == configs  # an entry without one would be `default`
    for c, info in zip(front["configs"], front["dataset_info"]):
        assert [s["name"] for s in info["splits"]] == [f["split"] for f in c["data_files"]]
        label = next(f for f in info["features"] if f["name"] == "label")
        names = label["dtype"]["class_label"]["names"]
        assert names == {str(k): v for k, v in enumerate(sorted(names.values()))} and ODD_LABEL in names.values()
    gen = mf.snapshot(built)  # the generation's own card: the same, its paths relative to it
    own = yaml.safe_load((gen / hub.README).read_text().split("\n---\n")[0][4:])
    assert own["dataset_info"] == front["dataset_info"]
    prefix = f"{mf.GENERATIONS}/{gen.name}/"
    assert [p[len(prefix) :] for p in front["configs"][0]["data_files"][0]["path"]] == own["configs"][0]["data_files"][
        0
    ]["path"]


def test_every_shard_column_has_a_feature_and_an_unknown_type_is_refused():
    feats = hub.features({"label": ["a"], "style": []})
    assert [f["name"] for f in feats] == SCHEMA.names
    assert next(f for f in feats if f["name"] == "style")["dtype"] == {"class_label": {"names": {}}}
    with pytest.raises(TypeError, match="column m: no Hugging Face feature"):
        hub.features({}, pa.schema([("m", pa.map_(pa.string(), pa.int32()))]))
