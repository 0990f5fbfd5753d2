"""Where the pages' files are: animgan's own (static/) and three.js, installed from the npm
registry into web/node_modules by `make venv` (npm ci on package-lock.json).  Only the files the
player imports, and three's licence, are ever served from it."""

from __future__ import annotations

import os
from pathlib import Path

HERE = Path(__file__).resolve().parent
STATIC = HERE / "static"
# URL path under /vendor/three/ -> file in the three package (nothing else of node_modules is served)
THREE_FILES = {
    "three.module.js": "build/three.module.js",
    "three.core.js": "build/three.core.js",
    "addons/controls/OrbitControls.js": "examples/jsm/controls/OrbitControls.js",
    "LICENSE": "LICENSE",
}


class MissingAssets(RuntimeError):
    """three.js is not installed where the pages look for it."""


def three_dir() -> Path:
    """The installed three package: $ANIMGAN_THREE_DIR, else web/node_modules/three."""
    d = Path(os.environ.get("ANIMGAN_THREE_DIR") or HERE / "node_modules" / "three")
    missing = [rel for rel in THREE_FILES.values() if not (d / rel).is_file()]
    if missing:
        raise MissingAssets(
            f"three.js is not installed in {d} (missing {missing[0]}): run `make venv` "
            f"(npm ci --prefix {HERE}) or point ANIMGAN_THREE_DIR at an installed three package"
        )
    return d
