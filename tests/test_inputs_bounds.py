"""Reliability, third round: how far a build's inputs reach and what a hostile JSON costs.

Links stay inside the roots named on the command line (`--follow-links` lets them out), never
into OUT; special files and dangling links in a folder are named, never opened; a build of
nothing but missing paths says so; a label sidecar nested 60,000 deep or holding a 5,000-digit
integer costs its labels, not the take, and as `--joint-map` is one usage error at the start;
a folder input's memory bound comes from the whole folder.  Inputs are the project's own sample
corpus (`pipeline.samples` writers)."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from reliability_helpers import cli, one_line_failure, sample_bvhs, shard_hashes  # noqa: E402

from animgan.adapters.base import adapter_for, memory_bound, read_label_sidecar  # noqa: E402
from animgan.pipeline.inputs import list_inputs  # noqa: E402
from animgan.schemas import manifest as mf  # noqa: E402

BUILD = ("--workers", "0", "--stages", "none", "-q")
BAD_JSON = {"deep": ("[" * 60000, "nested"), "digits": ("1" * 5000, "integer of 5000")}


def _snapshot(out: Path) -> Path:
    """The folder readers get (a generation of OUT where OUT has them)."""
    snap = getattr(mf, "snapshot", None)
    return snap(out) if snap else out


def _report(out: Path) -> dict:
    return json.loads((_snapshot(out) / mf.REPORT).read_text())


def _source_paths(out: Path) -> list[str]:
    return mf.read_table(out, columns=["source_path"]).column("source_path").to_pylist()


def _listed_paths(report: dict) -> list[str]:
    """Every path report.json lists as a file (failures, ignored, warnings), not the reasons."""
    return [f["path"] for f in report["failures"]] + report["ignored"] + list(report["warnings"])


def _failure(report: dict, name: str) -> str:
    reasons = [f["reason"] for f in report["failures"] if Path(f["path"]).name == name]
    assert len(reasons) == 1, report["failures"]
    return reasons[0]


@pytest.fixture
def linked_input(sample_corpus, tmp_path) -> tuple[Path, Path]:
    """in/ with a take, a link to a folder of two takes elsewhere and a link to a take elsewhere."""
    src, other = tmp_path / "in", tmp_path / "elsewhere"
    src.mkdir()
    other.mkdir()
    a, b, c, d = sample_bvhs(sample_corpus)[:4]
    shutil.copy(a, src / a.name)
    for f in (b, c, d):
        shutil.copy(f, other / f.name)
    (src / "linked").symlink_to(other, target_is_directory=True)
    (src / "one.bvh").symlink_to(other / d.name)
    (src / "loop").symlink_to(src, target_is_directory=True)  # inside the root: followed, and it ends
    return src, other


# ------------------------------------------------------------------ links out of the root
def test_a_link_out_of_the_root_is_reported_and_not_read(linked_input, tmp_path):
    src, other = linked_input
    out = tmp_path / "out"
    r = cli("build", src, "-o", out, *BUILD)
    assert r.returncode == 0, r.stderr
    rep = _report(out)
    for link in ("linked", "one.bvh"):
        why = _failure(rep, link)
        assert "outside the input folder" in why and str(other) in why and "--follow-links" in why, why
        assert f"{link}: a link to {other}" in r.stdout, r.stdout
    assert all(p.startswith("in/") and "linked" not in p and "one" not in p for p in _source_paths(out))
    assert all(Path(p).is_relative_to(src) for p in _listed_paths(rep)), rep
    names = {Path(i["path"]).name for i in json.loads((_snapshot(out) / mf.MANIFEST).read_text())["inputs"]}
    assert not names & {f.name for f in other.iterdir()}, names


def test_follow_links_reads_them_each_folder_once(linked_input, tmp_path):
    src, other = linked_input
    out = tmp_path / "out"
    r = cli("build", src, "-o", out, "--follow-links", *BUILD)
    assert r.returncode == 0, r.stderr
    assert _report(out)["failures"] == []
    paths = sorted(_source_paths(out))
    taken = {Path(p).name for p in paths}
    assert {f.name for f in other.iterdir()} <= taken, paths
    assert not any("loop" in p for p in paths), paths  # the cycle ended where its real folder repeated


def test_a_link_to_out_is_never_followed(sample_corpus, tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    shutil.copy(sample_bvhs(sample_corpus)[0], src)
    assert cli("build", src, "-o", out, *BUILD).returncode == 0  # OUT now holds a data set
    (src / "out_link").symlink_to(out, target_is_directory=True)
    (src / "current").symlink_to(_snapshot(out), target_is_directory=True)  # a folder inside OUT
    before = shard_hashes(out)
    r = cli("build", src, "-o", out, "--follow-links", *BUILD)
    assert r.returncode == 0, r.stderr
    rep = _report(out)
    for link in ("out_link", "current"):
        assert "a link into the build's output folder" in _failure(rep, link)
    assert rep["ignored"] == [] and shard_hashes(out) == before, rep["ignored"]


def test_proc_self_lists_nothing_from_proc(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    (src / "proc_self").symlink_to("/proc/self", target_is_directory=True)
    files, ignored, bad = list_inputs([src])
    assert files == [] and ignored == [] and len(bad) == 1, (len(files), len(ignored), bad[:3])
    assert "proc_self: a link to /proc/" in bad[0].error and "outside the input folder" in bad[0].error


# ------------------------------------------------------------------ special files, missing inputs
def test_fifo_and_dangling_link_in_a_folder_are_named_never_opened(sample_corpus, tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    shutil.copy(sample_bvhs(sample_corpus)[0], src)
    os.mkfifo(src / "pipe.bvh")  # opened, it would block the build
    (src / "gone.bvh").symlink_to(tmp_path / "moved_away.bvh")
    out = tmp_path / "out"
    r = cli("build", src, "-o", out, *BUILD, timeout=120)
    assert r.returncode == 0, r.stderr
    rep = _report(out)
    assert "not a regular file (a FIFO)" in _failure(rep, "pipe.bvh")
    assert "a dangling link" in _failure(rep, "gone.bvh") and "moved_away.bvh" in _failure(rep, "gone.bvh")
    assert "pipe.bvh: not a regular file (a FIFO)" in r.stdout and "gone.bvh: a dangling link" in r.stdout
    assert json.loads((_snapshot(out) / mf.MANIFEST).read_text())["totals"]["ok"] == 1
    assert cli("build", src, "-o", tmp_path / "strict", "--strict", *BUILD, timeout=120).returncode == 1


def test_a_device_reached_through_a_link_is_never_opened(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    (src / "zero.bvh").symlink_to("/dev/zero")
    files, _, bad = list_inputs([src], follow_links=True)
    assert files == [] and len(bad) == 1 and "a character device" in bad[0].error, bad


def test_a_build_of_only_missing_inputs_exits_1_and_leaves_out_alone(sample_corpus, tmp_path):
    out = tmp_path / "out"
    r = cli("build", tmp_path / "typo", tmp_path / "typo.bvh", "-o", out, *BUILD)
    assert r.returncode == 1 and one_line_failure(r.stderr) and "nothing to build" in r.stderr, r.stderr
    assert "typo.bvh: no such file or folder" in r.stderr and not out.exists()
    src = tmp_path / "in"
    src.mkdir()
    shutil.copy(sample_bvhs(sample_corpus)[0], src)
    assert cli("build", src, "-o", out, *BUILD).returncode == 0
    before = shard_hashes(out)
    os.mkfifo(tmp_path / "pipe")
    r = cli("build", tmp_path / "in_typo", tmp_path / "pipe", "-o", out, *BUILD)
    assert r.returncode == 1 and one_line_failure(r.stderr), r.stderr
    assert shard_hashes(out) == before  # a typo does not empty a built data set


# ------------------------------------------------------------------ hostile JSON
@pytest.mark.parametrize("case", sorted(BAD_JSON))
def test_a_bad_label_sidecar_costs_only_its_labels(sample_corpus, tmp_path, case):
    body, problem = BAD_JSON[case]
    src = tmp_path / "in"
    src.mkdir()
    take = Path(shutil.copy(sample_bvhs(sample_corpus)[0], src))
    side = take.with_suffix(".labels.json")
    side.write_text(body)
    out = tmp_path / "out"
    r = cli("build", src, "-o", out, *BUILD)
    assert r.returncode == 0 and "internal error" not in r.stdout + r.stderr, r.stdout + r.stderr
    rep = _report(out)
    assert rep["failures"] == []
    t = mf.read_table(out, columns=["label"])
    assert t.num_rows > 0 and set(t.column("label").to_pylist()) == {take.stem}  # the file name's label
    (warned,) = [w for ws in rep["warnings"].values() for w in ws if side.name in w]
    assert problem in warned and "sidecar not used" in warned, warned


# (the sample corpus's folder of a format, the sub-folder of its takes)
SIDECAR_FORMATS = (
    ("bvh", "."),
    ("humanml3d", "new_joints"),
    ("joint_csv", "."),
    ("optitrack", "."),
    ("smpl", "SampleSet/synthetic01"),
    ("vicon", "."),
)


@pytest.mark.parametrize("case", sorted(BAD_JSON))
def test_every_adapter_reading_label_sidecars_keeps_the_take(sample_corpus, tmp_path, case):
    """Each format of the sample corpus whose takes have a `.labels.json`: the take is read with a
    warning naming the sidecar (before: RecursionError, or the sidecar dropped without a word)."""
    body, problem = BAD_JSON[case]
    for fmt, sub in SIDECAR_FORMATS:
        shutil.copytree(sample_corpus / fmt, tmp_path / fmt)
        folder = tmp_path / fmt / sub
        side = sorted(folder.glob("*.labels.json"))[0]
        stem = side.name[: -len(".labels.json")]
        take = next(f for f in sorted(folder.glob(stem + ".*")) if f != side and adapter_for(f))
        side.write_text(body)
        takes = list(adapter_for(take).read(take))
        assert takes, fmt
        for t in takes:
            assert any(side.name in w and problem in w for w in t.warnings), (fmt, t.warnings)


@pytest.mark.parametrize("case", sorted(BAD_JSON))
def test_sidecar_readers_without_a_sample_take(tmp_path, case):
    """OpenPose and video label sidecars (read_label_sidecar) and KIT-ML's annotations."""
    from animgan.adapters.mmm.sidecars import sidecars

    body, problem = BAD_JSON[case]
    (tmp_path / "labels.json").write_text(body)
    got = read_label_sidecar(tmp_path / "labels.json")
    assert got["tags"] == ["bad-sidecar-json"] and problem in got["warnings"][0]
    (tmp_path / "x_annotations.json").write_text(body)
    side = sidecars(tmp_path / "x_mmm.xml")
    assert side["text"] == [] and any("x_annotations.json" in w and problem in w for w in side["warnings"])


@pytest.mark.parametrize("case", sorted(BAD_JSON))
def test_a_bad_joint_map_is_one_usage_error_at_the_start(sample_corpus, tmp_path, case):
    body, problem = BAD_JSON[case]
    bad = tmp_path / "map.json"
    bad.write_text(body)
    out = tmp_path / "out"
    r = cli("build", sample_bvhs(sample_corpus)[0], "-o", out, "--joint-map", bad, *BUILD)
    assert r.returncode == 2 and one_line_failure(r.stderr), r.stderr
    assert f"--joint-map {bad}" in r.stderr and problem in r.stderr, r.stderr
    assert not out.exists()


def test_bounded_json_parses_what_json_does_and_refuses_the_rest():
    from animgan.core import jsonsafe

    doc = {"a[": ['"]\\', {"b": [1, 2.5, None, "}}}"]}], "n": -(10**299)}
    text = json.dumps(doc)
    assert jsonsafe.loads(text) == doc and jsonsafe.nesting(text) == 4
    assert jsonsafe.loads("[" * 64 + "]" * 64) is not None
    for bad in ("[" * 65 + "]" * 65, "1" * 302, '{"a": NaN}'):
        with pytest.raises(jsonsafe.BadJSON):
            jsonsafe.loads(bad, finite=True)
    assert jsonsafe.loads('["' + "[" * 100 + '"]') == ["[" * 100]  # brackets in a string are text


# ------------------------------------------------------------------ the memory bound of a folder input
def _openpose_folder(folder: Path, frames: int) -> list[Path]:
    """OpenPose --write_json files, one per frame (one person standing still)."""
    folder.mkdir(parents=True)
    person = {"person_id": [-1], "pose_keypoints_2d": [round(100.0 + i, 3) for i in range(54)]}
    files = []
    for f in range(frames):
        p = folder / f"clip_{f:012d}_keypoints.json"
        p.write_text(json.dumps({"version": 1.3, "people": [person]}))
        files.append(p)
    return files


def test_a_folder_inputs_memory_and_time_bounds_come_from_the_whole_folder(tmp_path):
    from animgan.pipeline.local_pool import TIMEOUT_BASE_S, TIMEOUT_PER_MB_S, input_timeout, memory_limit

    files = _openpose_folder(tmp_path / "clip", 300)
    total = sum(f.stat().st_size for f in files)
    assert adapter_for(files[0]).name == "openpose"
    assert memory_limit(str(files[0]), None) == memory_bound(total) > memory_bound(files[0].stat().st_size)
    assert input_timeout(str(files[0]), None) == pytest.approx(TIMEOUT_BASE_S + TIMEOUT_PER_MB_S * total / 2**20)
    assert memory_limit(str(files[0]), 100) == 100 * 2**20  # --max-memory still decides
    bvh = tmp_path / "x.bvh"
    bvh.write_text("HIERARCHY\n")
    assert memory_limit(str(bvh), None) == memory_bound(bvh.stat().st_size)  # one file: its size
