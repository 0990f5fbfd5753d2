"""Group-disjoint splits and cross-source near-duplicates (pipeline.splits, pipeline.duplicates)."""

from __future__ import annotations

import json
import re
import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from animgan.pipeline import duplicates, splits
from animgan.pipeline.build import build
from animgan.schemas import manifest as mf

COLUMNS = ["seq_id", "source", "source_path", "subject", "split", "group_id", "clip_index", "meta_json"]


def _motion_of(source: str, source_path: str) -> str:
    """The sample motion a row was written from (each format names its files its own way)."""
    from animgan.pipeline.sample_corpus import motions
    from animgan.pipeline.samples import ntu as ntu_samples

    stem = Path(source_path).name.split(".")[0]
    if source == "ntu":
        return {ntu_samples.sample_name(m): m.name for m in motions(0) if ntu_samples.sample_name(m)}[stem]
    return re.match(r"([a-z]+_[a-z]+_\d+)", stem).group(1)


@pytest.fixture(scope="module")
def sample_builds(sample_corpus, tmp_path_factory):
    d = tmp_path_factory.mktemp("splits")
    return (
        build([sample_corpus], d / "one", progress=False, workers=2),
        build([sample_corpus], d / "all", progress=False, workers=2, keep_duplicates=True),
        d,
    )


def test_no_sample_motion_or_performer_in_two_splits(sample_builds):
    _, _, d = sample_builds
    t = mf.read_table(d / "all", columns=COLUMNS).to_pydict()
    by_motion, by_subject = defaultdict(set), defaultdict(set)
    for src, path, subj, split in zip(t["source"], t["source_path"], t["subject"], t["split"]):
        by_motion[_motion_of(src, path)].add(split)
        by_subject[subj].add(split)
    assert len(by_motion) == 18 and all(len(s) == 1 for s in by_motion.values()), by_motion
    assert all(len(s) == 1 for s in by_subject.values()), by_subject
    assert {s for v in by_motion.values() for s in v} == {"train", "val", "test"}


def test_same_motion_in_other_formats_is_found_and_kept_once(sample_builds):
    one, every, d = sample_builds
    t_all = mf.read_table(d / "all", columns=COLUMNS).to_pydict()
    t_one = mf.read_table(d / "one", columns=COLUMNS).to_pydict()
    motions_all = [_motion_of(s, p) for s, p in zip(t_all["source"], t_all["source_path"])]
    assert len(set(motions_all)) == 18 and len(motions_all) == every["totals"]["clips"] > 18
    # one copy of each motion's clips by default: as many rows as the motion with most clips has
    assert one["totals"]["clips"] + one["totals"]["near_duplicates_dropped"] == every["totals"]["clips"]
    kept = defaultdict(int)
    for s, p in zip(t_one["source"], t_one["source_path"]):
        kept[_motion_of(s, p)] += 1
    assert set(kept) == set(motions_all) and max(kept.values()) <= 2  # the 75 s take is two clips
    report = json.loads((mf.snapshot(d / "one") / mf.REPORT).read_text())
    assert len(report["near_duplicates"]) == one["totals"]["near_duplicates_dropped"]
    for r in report["near_duplicates"]:
        assert _motion_of(_source(r["path"]), r["path"]) == _motion_of(_source(r["same_as_path"]), r["same_as_path"])
        assert r["pose_error_cm"] < 5 and r["root_error_cm"] < 10
    # --keep-duplicates links each set by group_id
    groups = defaultdict(set)
    for m, c, g in zip(motions_all, t_all["clip_index"], t_all["group_id"]):
        groups[(m, c)].add(g)
    assert all(len(g) == 1 and next(iter(g)).startswith("dup:") for g in groups.values()), groups


def _source(path: str) -> str:
    return "ntu" if path.endswith(".skeleton") else "other"


def test_split_survives_resaving_and_rule_is_recorded(sample_corpus, tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    for f in sorted((sample_corpus / "bvh").glob("*.bvh"))[:6]:
        shutil.copy(f, src / f.name)
    a = build([src], tmp_path / "a", progress=False, workers=1, split_by="take")
    assert a["split"]["rule"] == "take" and a["split"]["groups"] == 6
    before = dict(zip(*mf.read_table(tmp_path / "a", columns=["source_path", "split"]).to_pydict().values()))
    for f in src.glob("*.bvh"):  # re-saved with Windows line endings: other bytes
        f.write_bytes(f.read_bytes().replace(b"\n", b"\r\n"))
    build([src], tmp_path / "a", progress=False, workers=1, split_by="take")
    after = dict(zip(*mf.read_table(tmp_path / "a", columns=["source_path", "split"]).to_pydict().values()))
    assert before == after
    with pytest.raises(ValueError, match="split rule"):
        build([src], tmp_path / "b", progress=False, split_by="bytes")


def test_ntu_cross_subject_follows_the_published_list(shared_data, tmp_path):
    from animgan.adapters.ntu.labels import XSUB_TRAIN

    files = sorted((shared_data / "ntu").glob("*.skeleton"))
    if not files:
        pytest.skip("no NTU skeleton files in the shared data")
    build(files, tmp_path / "out", progress=False, workers=1)
    t = mf.read_table(tmp_path / "out", columns=["subject", "split"]).to_pydict()
    for subj, split in zip(t["subject"], t["split"]):
        assert (split == "test") == (int(subj[1:]) not in XSUB_TRAIN), (subj, split)


def test_take_groups_ntu_camera_views_and_subject_links_takes():
    rows = [
        (
            "ntu",
            "ntu-rgbd-120",
            f"S001C00{c}P001R001A001.skeleton",
            "P001",
            {"setup": 1, "camera": c, "performer": 1, "replication": 1, "action": 1, "xsub_split": "train"},
        )
        for c in (1, 2, 3)
    ]
    rows += [("bvh", "cmu", f"{s}_{k:02d}.bvh", s, {}) for s in ("01", "02") for k in range(5)]
    for rule in splits.RULES:
        takes = [splits.take_of(*r[:4], r[4], rule) for r in rows]
        split, summary = splits.assign(takes)
        assert len(set(split[:3])) == 1  # three views, one take
        if rule == "take":
            assert summary["groups"] == 1 + 10
        else:
            assert summary["groups"] == 3 and len(set(split[3:8])) == 1 and len(set(split[8:])) == 1


def test_near_duplicate_search_finds_noisy_copies_only():
    rng = np.random.default_rng(0)
    n = 40
    base = rng.normal(0, 0.3, (n, 63)).astype(np.float32)
    root = np.cumsum(rng.normal(0, 0.02, (n, 3)), 0).astype(np.float32)
    clips = {
        0: (base, root),
        1: (base + rng.normal(0, 0.005, base.shape).astype(np.float32), root + 0.01),
        2: (rng.normal(0, 0.3, (n, 63)).astype(np.float32), root),
        3: (base, root),
    }
    inputs = {0: "A", 1: "B", 2: "C", 3: "A"}  # clip 3 comes from clip 0's input: never its duplicate
    prints = [duplicates.Print(i, inputs[i], n, duplicates.fingerprint(*clips[i])) for i in clips]
    pairs = duplicates.find(prints, lambda row: clips[row])
    assert [(p["a"], p["b"]) for p in pairs] == [(0, 1), (1, 3)]
    assert duplicates.first_of_sets(pairs) == {1: 0, 3: 0}


def test_rows_carry_paths_relative_to_the_input_root(sample_corpus, tmp_path):
    """The build machine's absolute paths do not travel in the rows; the manifest keeps them."""
    f = sorted((sample_corpus / "bvh").glob("*.bvh"))[0]
    single = tmp_path / "single.bvh"
    single.write_bytes(f.read_bytes() + b"\n")  # other bytes, the same motion: kept here
    m = build([sample_corpus / "bvh", single], tmp_path / "out", progress=False, workers=1, keep_duplicates=True)
    paths = mf.read_table(tmp_path / "out", columns=["source_path"]).column("source_path").to_pylist()
    assert f"bvh/{f.name}" in paths and "single.bvh" in paths
    assert not any(str(tmp_path) in p or p.startswith("/") for p in paths)
    assert any(i["path"] == str(single) for i in m["inputs"])
