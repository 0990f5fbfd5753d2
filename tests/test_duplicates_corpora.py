"""Duplicate detection on the real shared corpora (pipeline.duplicates through the build).

The known copies in the shared data (SOURCES.md): the loose `bvh/` samples repeat files of
`corpora/`, all byte for byte (sha256), so the build must report each pair as a byte duplicate.
No re-export (same motion, other bytes) ships in the data, so the test writes some from real
takes: re-saved with another number format, one source frame or half or one 5 fps frame cut from
the start, one 5 fps frame and a source frame cut from the end.  Each must land in one
near-duplicate set with its original.  The negatives are real takes of one actor that come
closest to each other (different styles of one Xia content clip, Bandai-Namco motions of one
style): none may be reported.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

import pytest

from animgan.pipeline.build import build
from animgan.schemas import manifest as mf

pytestmark = pytest.mark.slow

# (loose sample, its copy in corpora/): byte-identical
BYTE_PAIRS = [
    ("bvh/ganimator_xia_normal.bvh", "corpora/xia_style/angry_01_000.bvh"),
    ("bvh/ganimator_xia_proud.bvh", "corpora/xia_style/proud_01_000.bvh"),
    ("bvh/xia_angry_13_000.bvh", "corpora/xia_style/angry_13_000.bvh"),
    ("bvh/dataset-1_walk_normal_001.bvh", "corpora/bandai_dataset-1/dataset-1_walk_normal_001.bvh"),
]
# takes re-exported by the test: 120 fps Xia (5 frames at 5 fps), 30 fps Bandai walk, CMU walk
REEXPORTED = [
    "corpora/xia_style/neutral_13_000.bvh",
    "corpora/bandai_dataset-1/dataset-1_walk_happy_001.bvh",
    "bvh/pybvh_cmu_12_01_walk.bvh",
]
VARIANTS = ("numbers", "cut1", "half", "cutframe", "tail")
# different performances that come within 4-5 cm of each other at 5 fps
NEGATIVES = [
    "corpora/xia_style/proud_22_000.bvh",
    "corpora/xia_style/neutral_22_000.bvh",
    "corpora/xia_style/neutral_18_000.bvh",
    "corpora/xia_style/sexy_18_000.bvh",
    "corpora/bandai_dataset-1/dataset-1_bow_giant_001.bvh",
    "corpora/bandai_dataset-1/dataset-1_bow_chimpira_001.bvh",
    "corpora/bandai_dataset-1/dataset-1_bye_sad_001.bvh",
    "corpora/bandai_dataset-1/dataset-1_byebye_sad_001.bvh",
]


def _copy(shared: Path, rel: str, dst: Path) -> Path:
    """A shared file (and its Bandai-Namco label sidecar) into dst/<its folder>/."""
    src = shared / rel
    if not src.is_file():
        pytest.fail(f"{src}: missing from the shared data (see its SOURCES.md)")
    out = dst / Path(rel).parent.name / src.name
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, out)
    if src.with_suffix(".json").is_file():
        shutil.copyfile(src.with_suffix(".json"), out.with_suffix(".json"))
    return out


def _reexport(src: Path, kind: str, dst: Path) -> Path:
    """The same motion in other bytes: `kind` of VARIANTS (5 fps frames of the canonical rate)."""
    head, motion = src.read_text().split("MOTION", 1)
    lines = motion.strip().splitlines()
    frame_time = float(lines[1].split(":")[1])
    frames = [ln for ln in lines[2:] if ln.strip()]
    per = round(1 / frame_time / 5)  # source frames in one 5 fps frame
    if kind == "numbers":
        frames = [" ".join(f"{float(x):.4f}" for x in ln.split()) for ln in frames]
    elif kind == "cut1":
        frames = frames[1:]
    elif kind == "half":
        frames = frames[per // 2 :]
    elif kind == "cutframe":
        frames = frames[per:]
    elif kind == "tail":
        frames = frames[: -(per + 1)]
    out = dst / f"{src.stem}__{kind}.bvh"
    out.write_text(f"{head}MOTION\nFrames: {len(frames)}\nFrame Time: {frame_time:.6f}\n" + "\n".join(frames) + "\n")
    return out


def _sets(near: list[dict]) -> dict[str, str]:
    """path -> the first path of its near-duplicate set (a set's first maps to itself)."""
    first = {}
    for d in near:
        first[d["path"]] = d["same_as_path"]
        first.setdefault(d["same_as_path"], d["same_as_path"])
    return first


@pytest.fixture(scope="module")
def corpus_build(shared_data, tmp_path_factory):
    d = tmp_path_factory.mktemp("dup_corpora")
    inp = d / "in"
    files = {}
    for a, b in BYTE_PAIRS:
        files[a], files[b] = _copy(shared_data, a, inp / "a"), _copy(shared_data, b, inp / "b")
    for rel in REEXPORTED + NEGATIVES:
        files[rel] = _copy(shared_data, rel, inp / "c")
    (inp / "re").mkdir()
    re_exports = {(rel, k): _reexport(files[rel], k, inp / "re") for rel in REEXPORTED for k in VARIANTS}
    m = build([inp], d / "out", progress=False, workers=2, keep_duplicates=True)
    report = json.loads((mf.snapshot(d / "out") / mf.REPORT).read_text())
    return files, re_exports, m, report


def test_byte_identical_copies_in_the_corpora_are_one_input(corpus_build):
    files, _, m, report = corpus_build
    same_as = {}
    for d in report["duplicates"]:
        got = re.search(r"same content as (.+?); its clips come from that file", d["reason"])
        assert got, d
        same_as[d["path"]] = got.group(1)
    for a, b in BYTE_PAIRS:
        assert hashlib.sha256(files[a].read_bytes()).digest() == hashlib.sha256(files[b].read_bytes()).digest(), (a, b)
        assert same_as.get(str(files[b])) == str(files[a]), (a, b, report["duplicates"])
    assert len(same_as) == len(BYTE_PAIRS) == m["totals"]["duplicates"]
    assert {i["path"] for i in m["inputs"] if i["status"] == "duplicate"} == {str(files[b]) for _, b in BYTE_PAIRS}


def test_reexported_takes_are_found_with_their_original(corpus_build):
    files, re_exports, m, report = corpus_build
    first = _sets(report["near_duplicates"])
    for rel in REEXPORTED:
        group = {str(files[rel])} | {str(re_exports[(rel, k)]) for k in VARIANTS}
        missed = [p for p in group if p not in first]
        assert not missed, (rel, missed)
        assert len({first[p] for p in group}) == 1, (rel, {p: first[p] for p in group})  # one set
        members = {p for p, f in first.items() if f == first[str(files[rel])]}
        assert members == group, (rel, members - group)  # nothing else in it
    for d in report["near_duplicates"]:
        assert d["pose_error_cm"] < 5 and d["root_error_cm"] < 10, d
    # one row per set is left unlinked; the rest repeat it
    assert m["totals"]["near_duplicates"] == len(REEXPORTED) * len(VARIANTS)


def test_different_performances_are_not_duplicates(corpus_build):
    files, _, _, report = corpus_build
    flagged = {d["path"] for d in report["near_duplicates"]} | {d["same_as_path"] for d in report["near_duplicates"]}
    wrong = sorted(rel for rel in NEGATIVES + [b for pair in BYTE_PAIRS for b in pair] if str(files[rel]) in flagged)
    assert not wrong, [
        d
        for d in report["near_duplicates"]
        if d["path"] in {str(files[r]) for r in wrong} or d["same_as_path"] in {str(files[r]) for r in wrong}
    ]


def test_repeated_takes_of_one_gesture_are_kept_in_one_split(shared_data, tmp_path):
    """Two takes of one simple Bandai-Namco gesture by one actor are 0.5 cm apart at 5 fps, as
    close as a re-export: the canonical clips cannot tell them apart.  Within one collection
    (same adapter and data set) such a pair is kept, both clips, in one split group (no leak
    either way); only a copy from another collection is left out."""
    takes = [f"corpora/bandai_dataset-2/dataset-2_raise-up-left-hand_normal_00{k}.bvh" for k in (4, 5)]
    paths = [_copy(shared_data, rel, tmp_path / "in") for rel in takes]
    m = build([tmp_path / "in"], tmp_path / "out", progress=False, workers=1)
    report = json.loads((mf.snapshot(tmp_path / "out") / mf.REPORT).read_text())
    assert hashlib.sha256(paths[0].read_bytes()).digest() != hashlib.sha256(paths[1].read_bytes()).digest()
    assert [d["same_collection"] and d["kept"] for d in report["near_duplicates"]] == [True]
    rows = mf.read_table(tmp_path / "out", columns=["source_path", "split"]).to_pylist()
    assert len(rows) == 2 and len({r["split"] for r in rows}) == 1
    assert m["totals"]["near_duplicates_dropped"] == 0
