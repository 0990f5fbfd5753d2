"""The import rules of the source tree (tools/check_layers.py): layers, cycles, private names."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tools"))
import check_layers  # noqa: E402


def test_the_tree_keeps_the_import_rules():
    assert check_layers.problems(REPO) == []
    r = subprocess.run([sys.executable, str(REPO / "tools" / "check_layers.py")], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout


def _copy(tmp_path: Path) -> Path:
    repo = tmp_path / "repo"
    repo.mkdir()
    shutil.copy(REPO / "pyproject.toml", repo)
    for folder in ("animgan", "core", "formats", "ops", "schemas", "adapters", "pipeline", "model"):
        shutil.copytree(REPO / folder, repo / folder, ignore=shutil.ignore_patterns("__pycache__"))
    return repo


def test_it_finds_each_kind_of_break(tmp_path):
    """A copy of the tree with one break of each rule: each is reported, naming the module."""
    repo = _copy(tmp_path)
    (repo / "core" / "upward.py").write_text("def f():\n    from animgan.pipeline import build\n    return build\n")
    (repo / "ops" / "cyc_a.py").write_text("from animgan.ops import cyc_b\n")
    (repo / "ops" / "cyc_b.py").write_text("from animgan.ops.cyc_a import *\n")
    (repo / "model" / "peek.py").write_text(
        "from animgan.model.generate import _secret\nfrom animgan.pipeline import build as b\nx = b._hidden\n"
    )
    found = "\n".join(check_layers.problems(repo))
    assert "animgan.core.upward:2: imports animgan.pipeline.build (core may not import pipeline" in found
    assert "import cycle: animgan.ops.cyc_a <-> animgan.ops.cyc_b" in found
    assert "animgan.model.peek:1: imports _secret from animgan.model.generate, a private name" in found
    assert "animgan.model.peek:3: uses animgan.pipeline.build._hidden, a private name" in found
    assert check_layers.main([str(repo)]) == 1
