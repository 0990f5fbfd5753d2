"""`animgan build --label-map FILE` (issue 31): corpora name one style two ways (`normal` /
`neutral`); a JSON map renames labels and styles in every clip the build writes, is recorded in
the manifest, and a changed map gives a new generation with the new names, never the old."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest

from animgan.cli import main
from animgan.pipeline.build import build
from animgan.pipeline.label_map import LabelMapError, label_map_of, read_label_map
from animgan.schemas import manifest as mf

BUILD = ["--workers", "0", "-q"]


def _names(out: Path, folder: str | None = None) -> tuple[list, list]:
    """(labels, styles) of every clip of OUT's current generation (or of one of its stage sets)."""
    snap = mf.snapshot(out)
    t = mf.read_table(snap / folder if folder else snap, columns=["label", "style"])
    return t.column("label").to_pylist(), t.column("style").to_pylist()


def _write(path: Path, doc) -> Path:
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


@pytest.fixture(scope="module")
def bvh(sample_corpus, tmp_path_factory) -> Path:
    """The sample corpus's BVH takes (labels walk, run, ...; styles neutral, energetic, tired)."""
    src = tmp_path_factory.mktemp("lm") / "in"
    shutil.copytree(sample_corpus / "bvh", src)
    return src


@pytest.fixture(scope="module")
def plain(bvh, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plain") / "out"
    build([bvh], out, progress=False, workers=0)
    return out


def test_the_map_renames_labels_and_styles_and_the_manifest_records_it(bvh, plain, tmp_path, capsys):
    labels0, styles0 = _names(plain)
    assert "walk" in labels0 and "neutral" in styles0
    f = _write(tmp_path / "map.json", {"label": {"walk": "stroll"}, "style": {"neutral": "normal"}})
    out = tmp_path / "out"
    assert main(["build", str(bvh), "-o", str(out), "--stages", "negatives", "--label-map", str(f), *BUILD]) == 0
    labels, styles = _names(out)
    assert labels == ["stroll" if x == "walk" else x for x in labels0]  # the same clips, in the same order
    assert styles == ["normal" if x == "neutral" else x for x in styles0]
    rec = mf.label_map(mf.load(out))
    assert rec == {
        "path": str(f),
        "sha256": hashlib.sha256(f.read_bytes()).hexdigest(),
        "label": {"walk": "stroll"},
        "style": {"neutral": "normal"},
        "renamed": {"label": {"walk": labels.count("stroll")}, "style": {"neutral": styles.count("normal")}},
    }
    assert "renamed by" in capsys.readouterr().out
    # the stages read the shards: their clips carry the new names too
    neg_labels, neg_styles = _names(out, "negatives")
    assert neg_labels and not {"walk"} & set(neg_labels) and not {"neutral"} & set(neg_styles)
    assert main(["info", str(out)]) == 0
    assert "walk -> stroll" in capsys.readouterr().out
    assert mf.label_map(mf.load(plain)) is None  # a build without a map records none


def test_another_map_makes_a_new_generation_with_its_names(bvh, tmp_path, capsys):
    out = tmp_path / "out"
    one = _write(tmp_path / "one.json", {"label": {"walk": "stroll"}})
    two = _write(tmp_path / "two.json", {"label": {"walk": "amble"}, "style": {"tired": "weary"}})
    build([bvh], out, progress=False, workers=0, label_map=one)
    first = mf.snapshot(out)
    build([bvh], out, progress=False, workers=0, label_map=two)
    second = mf.snapshot(out)
    assert second != first
    labels, styles = _names(out)
    assert "amble" in labels and not {"walk", "stroll"} & set(labels) and "weary" in styles and "tired" not in styles
    assert "stroll" in mf.read_table(first).column("label").to_pylist()  # a reader of the old one keeps its own
    report = json.loads((second / mf.REPORT).read_text())
    assert report["reused"]["inputs_read"] == 0 and report["reused"]["shards"] is False  # parts kept, shards new
    assert mf.label_map(mf.load(out))["sha256"] == hashlib.sha256(two.read_bytes()).hexdigest()
    # the same map again: the shards it wrote are taken as they are
    shards = mf.load(out)["shards"]
    build([bvh], out, progress=False, workers=0, label_map=two)
    assert (
        mf.load(out)["shards"] == shards and json.loads((mf.snapshot(out) / mf.REPORT).read_text())["reused"]["shards"]
    )
    # no map: the sources' own names, and the build says the previous one renamed them
    capsys.readouterr()
    assert main(["build", str(bvh), "-o", str(out), "--stages", "none", *BUILD]) == 0
    assert "walk" in _names(out)[0] and mf.label_map(mf.load(out)) is None
    assert "the previous generation renamed labels with" in capsys.readouterr().out


def test_workers_write_the_same_renamed_shards(bvh, tmp_path):
    """Shards written a shard a task count each renamed row once and are those written here."""
    doc = {"label": {"walk": "stroll", "run": "jog"}, "style": {"neutral": "normal"}}
    here = build([bvh], tmp_path / "here", progress=False, workers=0, shard_rows=3, label_map=doc)
    there = build([bvh], tmp_path / "there", progress=False, workers=2, shard_rows=3, label_map=doc)
    assert len(here["shards"]) > 4
    assert there["shards"] == here["shards"] and there[mf.LABEL_MAP] == here[mf.LABEL_MAP]
    labels, _ = _names(tmp_path / "here")
    assert here[mf.LABEL_MAP]["renamed"]["label"] == {"run": labels.count("jog"), "walk": labels.count("stroll")}


def test_a_name_that_renames_nothing_is_said(bvh, tmp_path, capsys):
    f = _write(tmp_path / "typo.json", {"style": {"nuetral": "normal"}})
    assert (
        main(["build", str(bvh), "-o", str(tmp_path / "out"), "--stages", "none", "--label-map", str(f), *BUILD]) == 0
    )
    assert "style 'nuetral' matched no clip" in capsys.readouterr().out
    assert mf.label_map(mf.load(tmp_path / "out"))["renamed"] == {"style": {"nuetral": 0}}


@pytest.mark.parametrize(
    ("doc", "why"),
    [
        ('{"labels": {"a": "b"}}', "unknown key 'labels'"),
        ('{"style": {"normal": 3}}', "is not a string"),
        ('{"style": {"normal": "neutral", "normal": "calm"}}', "style 'normal' is mapped twice ('neutral' and 'calm')"),
        ('{"label": {}, "label": {}}', "'label' is given twice"),
        ('{"label": ["a", "b"]}', "label: give an object"),
        ('["a"]', "give an object"),
        ('{"label": {"a": ""}}', "is not a name"),
        ('{"label": {"a": "b\\nc"}}', "is not a name"),
        ('{"label": ', "not valid JSON"),
        (None, "No such file"),
    ],
)
def test_a_bad_map_exits_2_naming_the_file_and_writes_nothing(bvh, tmp_path, capsys, doc, why):
    f = tmp_path / "map.json"
    if doc is not None:
        f.write_text(doc)
    out = tmp_path / "out"
    assert main(["build", str(bvh), "-o", str(out), "--label-map", str(f), *BUILD]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"--label-map {f}: " in err and why in err, err
    assert not out.exists()


def test_the_map_is_applied_once():
    """A new name is not looked up again: two names can swap."""
    m = label_map_of({"label": {"a": "b", "b": "a"}})
    import pyarrow as pa

    from animgan.schemas.shards import SCHEMA

    t = SCHEMA.empty_table().select(["label", "style"])
    t = pa.table({"label": ["a", "b", None, "c"], "style": ["x"] * 4}, schema=t.schema)
    assert m.apply(t).column("label").to_pylist() == ["b", "a", None, "c"]
    assert not label_map_of({}) and label_map_of({"style": {"x": "y"}}).mapping() == {"style": {"x": "y"}}
    # the same renames in another layout are the same map (the shard cache's key); the file's bytes are its SHA-256
    assert label_map_of({"label": {"b": "a", "a": "b"}}).key() == m.key()


def test_read_label_map_names_the_file(tmp_path):
    f = _write(tmp_path / "m.json", "\xff")
    f.write_bytes(b"\xff\xfe")
    with pytest.raises(LabelMapError, match=f"{f}: not UTF-8"):
        read_label_map(f)
