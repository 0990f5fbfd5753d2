"""What a new user expects of the command line (issue 31): no abbreviations, an unknown option or
command answered with the command's own usage and the closest valid name, messages that name the
real cause (a missing folder, an empty build), `info` by label and style per split, short human
summaries at the end of train and evaluate, and an install without setuptools warnings.  The
behaviour of a process is tested on real `animgan` processes."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from reliability_helpers import cli

from animgan import cli as animgan_cli
from animgan.schemas import manifest as mf

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> Path:
    """A small labelled build with its stages (augmented and negative clips beside the real)."""
    from animgan.pipeline.sample_corpus import write_corpus

    d = tmp_path_factory.mktemp("labelled")
    write_corpus(d / "in", seed=0, formats=["bvh"])
    r = cli("build", d / "in", "-o", d / "out", "-q", "--workers", "1", "--embedding-epochs", "1")
    assert r.returncode == 0, r.stderr
    return d / "out"


@pytest.fixture(scope="module")
def empty_build(tmp_path_factory) -> Path:
    """A build whose every input was refused: 0 clips."""
    d = tmp_path_factory.mktemp("empty")
    (d / "bad.bvh").write_text("not a BVH file\n")
    r = cli("build", d / "bad.bvh", "-o", d / "out", "-q", "--workers", "1")
    assert r.returncode == 0, r.stderr
    return d / "out"


# 1. No abbreviations; unknown options and commands


def test_no_parser_takes_abbreviations():
    for name in animgan_cli.COMMANDS:
        p = animgan_cli.parser(name)
        assert not p.allow_abbrev
        assert not animgan_cli._subparser(p, name).allow_abbrev, name


def test_epoch_is_not_taken_as_epochs(tmp_path):
    r = cli("train", tmp_path, "-o", tmp_path / "run", "--epoch", "1")
    assert r.returncode == 2, r.stderr
    assert "animgan train: unknown option --epoch (did you mean --epochs?)" in r.stderr
    assert "usage: animgan train" in r.stderr and not (tmp_path / "run").exists()


def test_unknown_option_shows_the_commands_own_usage(tmp_path):
    r = cli("build", tmp_path / "x", "-o", tmp_path / "y", "--wrokers", "2")
    assert r.returncode == 2, r.stderr
    assert "animgan build: unknown option --wrokers (did you mean --workers?)" in r.stderr
    assert "usage: animgan build" in r.stderr and "usage: animgan [-h]" not in r.stderr
    r = cli("info", tmp_path, "--jsno")
    assert r.returncode == 2 and "animgan info: unknown option --jsno (did you mean --json?)" in r.stderr


def test_unknown_command_names_the_closest():
    r = cli("biuld", "x")
    assert r.returncode == 2, r.stderr
    assert "unknown command 'biuld' (did you mean build?)" in r.stderr and "invalid choice" not in r.stderr


# 2. Messages that name the real cause

MISSING = {
    "info": lambda m, t: ["info", m],
    "validate": lambda m, t: ["validate", m],
    "view": lambda m, t: ["view", m, "--port", "0"],
    "export-bvh": lambda m, t: ["export-bvh", m, "--id", "x", "-o", t / "x.bvh"],
    "export-gltf": lambda m, t: ["export-gltf", m, "--id", "x", "-o", t / "x.glb"],
    "train": lambda m, t: ["train", m, "-o", t / "run"],
    "evaluate": lambda m, t: ["evaluate", t, "--shards", m, "-o", t / "report"],
}


@pytest.mark.parametrize("command", sorted(MISSING))
def test_a_missing_folder_is_named_as_missing(command, tmp_path):
    (tmp_path / "unified").mkdir()
    r = cli(*MISSING[command](tmp_path / "unifed", tmp_path))
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    assert f"{tmp_path / 'unifed'}: no such data set folder (did you mean {tmp_path / 'unified'}?)" in r.stderr
    assert "manifest" not in r.stderr


def test_training_an_empty_build_says_it_has_0_clips(empty_build, tmp_path):
    r = cli("train", empty_build, "-o", tmp_path / "run", "--epochs", "1")
    assert r.returncode == 1, r.stderr
    assert "the build has 0 clips" in r.stderr and str(mf.snapshot(empty_build) / mf.REPORT) in r.stderr
    assert "embedding" not in r.stderr and "Traceback" not in r.stderr


# 3. info: labels and styles per split


def test_info_counts_labels_and_styles_per_split(build):
    r = cli("info", build, "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    real = mf.read_table(mf.snapshot(build), columns=["label", "style", "split", "kind"]).to_pylist()
    real = [row for row in real if row["kind"] == "real"]
    for key, column in (("labels_by_split", "label"), ("styles_by_split", "style")):
        for value, per in info[key].items():
            for split, n in per.items():
                assert n == sum(1 for x in real if x[column] == value and x["split"] == split), (key, value, split)
        assert sum(sum(per.values()) for per in info[key].values()) == len(real)
    derived = info["derived_by_split"]
    augmented = mf.read_stage_table(mf.snapshot(build), mf.snapshot(build) / "augmented", columns=["split"])
    assert sum(derived["augmented"].values()) == augmented.num_rows > 0 and "negative" in derived
    assert info["clips"] == len(real) and "by_split" in info  # what it printed before stays
    text = cli("info", build).stdout
    assert "real clips by label:" in text and "real clips by style:" in text and "derived clips by kind:" in text
    assert "augmented" in text and next(iter(info["labels_by_split"])) in text


# 4. Human summaries at the end of train and evaluate


def test_train_ends_with_a_short_summary(build, tmp_path):
    run = tmp_path / "run"
    r = cli("train", build, "-o", run, "--epochs", "1", "--max-steps-per-epoch", "1", "--no-progress")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) <= 5 and "{" not in r.stdout, r.stdout
    assert lines[0].startswith("trained stc: 1 epoch(s)") and "loss_d" in r.stdout
    assert f"run: {run}" in r.stdout
    assert json.loads((run / "summary.json").read_text())["epochs"] == 1  # the numbers stay in the file


def test_evaluate_ends_with_the_verdict_and_key_numbers(tmp_path, monkeypatch, capsys):
    from animgan.model import evaluate as model_evaluate

    mean = lambda x: {"mean": x, "lo": x, "hi": x}  # noqa: E731
    results = {
        "summary": {
            n: {"feature_distance": mean(v), "dtw": mean(v), "agreement": mean(v), "fid": mean(v), "other": mean(9)}
            for n, v in (("stc", 0.1), ("cgan", 0.2), ("real", 0.05), ("retrieval", 0.3))
        },
        "verdict": {"decided": True, "text": "**STC-GAN beats C-GAN** on similarity."},
    }
    monkeypatch.setattr(model_evaluate, "evaluate", lambda *a, **k: results)
    (tmp_path / "run").mkdir()
    (tmp_path / "data").mkdir()
    args = ["evaluate", str(tmp_path / "run"), "--shards", str(tmp_path / "data"), "-o", str(tmp_path / "report")]
    assert animgan_cli.main(args) == 0
    out = capsys.readouterr().out
    assert "{" not in out and len(out.strip().splitlines()) <= 6, out
    assert f"report: {tmp_path / 'report' / 'report.md'}" in out and "results.json" in out
    assert "verdict: STC-GAN beats C-GAN on similarity." in out and "**" not in out
    assert "stc: feature_distance 0.1" in out and "cgan:" in out and "retrieval" not in out and "other" not in out


# 5. An install without setuptools warnings, package data kept


def test_the_wheel_builds_without_warnings_and_keeps_its_data(tmp_path):
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc")
    for name in ("animgan", "adapters", "core", "formats", "ops", "pipeline", "schemas", "model", "web"):
        shutil.copytree(REPO / name, src / name, ignore=ignore, symlinks=True)
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(REPO / name, src / name)
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "w")],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "absent from the" not in r.stdout + r.stderr and "BuildBackendWarning" not in r.stdout + r.stderr
    names = set(zipfile.ZipFile(next((tmp_path / "w").glob("*.whl"))).namelist())
    for want in (
        "animgan/web/static/player.js",
        "animgan/web/viewer/templates/viewer.html",
        "animgan/web/study/templates/study.html",
        "animgan/adapters/mmm/mmm_model.json",
        "animgan/adapters/smpl_template.json",
    ):
        assert want in names, want
    if (REPO / "web" / "node_modules" / "three").is_dir():  # after `npm ci` (make venv)
        assert "animgan/web/node_modules/three/build/three.module.js" in names


@pytest.mark.parametrize("command", ["train", "evaluate", "generate", "build"])
def test_help_loads_no_torch(command):
    """A command's --help answers without loading torch (issue 31: train --help took 3.1 s)."""
    code = (
        "import sys\n"
        "from animgan.cli import main\n"
        "try:\n"
        f"    main([{command!r}, '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage: animgan" in r.stdout
