"""What `animgan build` says while it runs (issue 31: "the build goes quiet"): what it found, each
phase as it starts, each stage's line as that stage ends, the total time, and what a rebuild
reused; `-q` says no more than before."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from animgan.cli import main
from animgan.pipeline import stages
from animgan.pipeline.stages import StageSettings, run_stages

BUILD = ["--workers", "0", "--stages", "negatives"]


@pytest.fixture(scope="module")
def bvh(sample_corpus, tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("progress") / "in"
    shutil.copytree(sample_corpus / "bvh", src)
    return src


def _build(capsys, *args) -> tuple[str, str]:
    assert main(["build", *map(str, args)]) == 0
    got = capsys.readouterr()
    return got.out, got.err


def test_a_build_says_what_it_found_each_phase_and_the_time_and_a_rebuild_what_it_reused(bvh, tmp_path, capsys):
    n = len(list(bvh.glob("*.bvh")))
    out = tmp_path / "out"
    stdout, stderr = _build(capsys, bvh, "-o", out, *BUILD)
    phases = [
        f"found {n} input(s) to read",
        "row planning: near-duplicates and splits of",
        "assembly: ",
        "stage negatives",
    ]
    at = [stderr.find(p) for p in phases]
    assert -1 not in at and at == sorted(at), stderr  # said in the order they run
    assert "stage negatives: ok in" in stdout and "build took" in stdout.splitlines()[-1]
    assert "reused" not in stdout  # a first build reused nothing

    stdout, stderr = _build(capsys, bvh, "-o", out, *BUILD)
    assert f"found {n} input(s): {n} unchanged since the last build" in stderr and "ingest" not in stderr
    assert f"reused: {n} of {n} input(s) unchanged (their parts; 0 read again), the shards too" in stdout
    assert "stage negatives: ok, reused" in stdout

    (bvh / "walk_neutral_00.bvh").unlink()  # one input fewer: the others' parts are still taken
    stdout, _ = _build(capsys, bvh, "-o", out, *BUILD)
    assert f"reused: {n - 1} of {n - 1} input(s) unchanged" in stdout and "shards written again" in stdout
    assert "stage negatives: ok in" in stdout  # new shards: the stage ran again


def test_quiet_says_no_more_than_before(sample_corpus, tmp_path, capsys):
    src = tmp_path / "in"
    shutil.copytree(sample_corpus / "bvh", src)
    lines = []
    for _ in range(2):  # a first build and a rebuild: the same lines (a stage's says whether it was reused)
        stdout, stderr = _build(capsys, src, "-o", tmp_path / "out", *BUILD, "-q")
        assert stderr == ""
        assert "  reused:" not in stdout and "build took" not in stdout and "found" not in stdout
        assert stdout.splitlines()[-1].startswith("published ")
        lines.append([line.split(":")[0].split(" ")[0] for line in stdout.splitlines()])
    assert lines[0] == lines[1]


def test_each_stage_is_said_as_it_ends(tmp_path, monkeypatch, capsys):
    """The line of a stage comes when it ends, before the next starts (not all four at the end)."""
    events: list[str] = []

    def stage(name):
        def run(out, st, progress):
            events.append(f"run {name}")
            return {"clips": 1} if name != "b" else {"reused": True}

        return run

    monkeypatch.setattr(stages, "STAGES", [(n, stage(n)) for n in ("a", "b", "c")])
    monkeypatch.setattr("animgan.pipeline.hub.write_readme", lambda out: None)  # no data set here to describe
    res = run_stages(tmp_path, StageSettings(), progress=True, on_stage=lambda name, r: events.append(f"said {name}"))
    assert events == ["run a", "said a", "run b", "said b", "run c", "said c"]
    assert res["b"]["reused"] is True and "reused" not in res["a"]
    assert capsys.readouterr().err.splitlines() == ["stage a ...", "stage b ...", "stage c ..."]
