"""Type-check the `animgan` package as it is installed: mypy cannot follow setuptools' package-dir
mapping (adapters/ -> animgan.adapters, ...) through an editable install, so this lays the
package out as installed - a tree of links under build/typecheck/ made from pyproject.toml's
package-dir - and runs mypy on it.  Settings are pyproject.toml's [tool.mypy].

    python tools/typecheck.py          # exit status is mypy's

$ANIMGAN_TYPECHECK_TREE puts the tree (and mypy's cache beside it) elsewhere, so that two checks
can run at once.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import tomllib

REPO = Path(__file__).resolve().parent.parent
TREE = Path(os.environ.get("ANIMGAN_TYPECHECK_TREE") or REPO / "build" / "typecheck")


def link_tree(repo: Path = REPO, tree: Path = TREE) -> Path:
    """build/typecheck/animgan/... linking every module of every package, subpackages in its
    folder included, to its source file."""
    dirs = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    shutil.rmtree(tree, ignore_errors=True)
    for pkg, folder in dirs.items():
        root = repo / folder
        for f in sorted(root.rglob("*.py")):
            dest = tree.joinpath(*pkg.split("."), *f.relative_to(root).parent.parts)
            dest.mkdir(parents=True, exist_ok=True)
            os.symlink(f, dest / f.name)
    return tree


def main() -> int:
    tree = link_tree()
    env = {**os.environ, "MYPYPATH": str(tree)}
    cache = tree.parent / f"{tree.name}-mypy-cache"
    cmd = [sys.executable, "-m", "mypy", "--config-file", str(REPO / "pyproject.toml"), "--cache-dir", str(cache)]
    cmd += ["-p", "animgan"]
    return subprocess.run(cmd, cwd=tree, env=env).returncode


if __name__ == "__main__":
    sys.exit(main())
