"""The builds the viewer tests look at, and how the viewer opens a build: the sample corpus built
once per session with its stages (shared by the viewer test files through the session's temporary
folder), refusals of what is not a build, stale stage sets left out, and `animgan view` itself."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from animgan.cli import main
from animgan.schemas import manifest as mf
from animgan.web.viewer.dataset import NotABuild, open_build

REPO = Path(__file__).resolve().parents[1]


def sample_build(tmp_path_factory, sample_corpus: Path) -> Path:
    """The sample corpus built with its augmented and negative clips, once per test session."""
    from animgan.pipeline.build import build
    from animgan.pipeline.stages import StageSettings, run_stages

    out = tmp_path_factory.getbasetemp() / "viewer-sample-build"
    if not (mf.snapshot(out) / "stages.json").is_file():
        build([sample_corpus], out, progress=False, workers=1)
        stages = ["embedding", "augment", "negatives"]
        run_stages(out, StageSettings(embedding_epochs=5), progress=False, only=stages)
    return out


def one_file_build(folder: Path, source: Path) -> tuple[Path, Path]:
    """A build of a copy of one input file (a test may change or remove it): (OUT, the copy)."""
    from animgan.pipeline.build import build

    (folder / "in").mkdir(parents=True)
    copy = folder / "in" / source.name
    shutil.copy(source, copy)
    build([folder / "in"], folder / "out", progress=False, workers=1)
    return folder / "out", copy


@pytest.fixture(scope="module")
def viewer_build(tmp_path_factory, sample_corpus) -> Path:
    return sample_build(tmp_path_factory, sample_corpus)


def test_the_sample_build_has_every_kind(viewer_build):
    b = open_build(viewer_build)
    assert [s.name for s in b.sets] == ["shards", "augmented", "negatives"] and not b.skipped
    assert all(s.rows > 0 for s in b.sets) and b.fps == 5.0
    assert b.inputs and all(rec[0].status == "ok" for rec in b.inputs.values())


def test_what_is_not_a_build_is_refused(tmp_path, viewer_build, capsys):
    with pytest.raises(NotABuild, match="no manifest"):
        open_build(tmp_path)
    assert main(["view", str(tmp_path)]) == 2
    assert "is not a build the viewer can show" in capsys.readouterr().err
    # a shard whose size is not the manifest's is refused by name
    copy = tmp_path / "copy"
    shutil.copytree(viewer_build, copy)
    shard = mf.snapshot(copy) / mf.load(copy)["shards"][0]["path"]
    with open(shard, "ab") as f:
        f.write(b"\0")
    with pytest.raises(NotABuild, match=shard.name):
        open_build(copy)
    assert main(["view", str(viewer_build), "--run", str(tmp_path)]) == 2
    assert "not a training run" in capsys.readouterr().err


def test_a_stale_stage_set_is_left_out_and_named(tmp_path, viewer_build):
    copy = tmp_path / "copy"
    shutil.copytree(viewer_build, copy)
    m = json.loads((mf.snapshot(copy) / "augmented" / mf.MANIFEST).read_text())
    m["ingest"] = "0" * 64  # made from other ingest shards
    (mf.snapshot(copy) / "augmented" / mf.MANIFEST).write_text(json.dumps(m))
    b = open_build(copy)
    assert [s.name for s in b.sets] == ["shards", "negatives"]
    assert len(b.skipped) == 1 and b.skipped[0].startswith("augmented:")


def test_animgan_view_serves_on_127_0_0_1(viewer_build, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "animgan", "view", str(viewer_build), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("animgan view: http://127.0.0.1:"), line
        url = line.split()[2]
        with urllib.request.urlopen(url + "api/info", timeout=30) as r:
            info = json.load(r)
        assert info["clips"] == sum(s.rows for s in open_build(viewer_build).sets)
        with urllib.request.urlopen(url, timeout=30) as r:
            assert b'src="/static/viewer.js"' in r.read()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
