"""Helpers of the reliability tests and the soak (`make robustness`): the CLI in a real process,
inputs made from the project's own sample corpus, and a fresh build to compare against."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from animgan.schemas import manifest as mf


def cli(*args, timeout: float = 300, env: dict | None = None, **kw) -> subprocess.CompletedProcess:
    """`animgan ARGS` in its own process, as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "animgan", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
        **kw,
    )


def cli_popen(*args, **kw) -> subprocess.Popen:
    """`animgan ARGS` started in a new session (its own process group, as a terminal's job)."""
    return subprocess.Popen(
        [sys.executable, "-m", "animgan", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        **kw,
    )


def one_line_failure(stderr: str) -> bool:
    """A CLI failure as the contract says: no traceback, one line naming the problem."""
    lines = [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("ingest")]
    return "Traceback" not in stderr and len(lines) == 1


def sample_bvhs(sample_corpus: Path) -> list[Path]:
    return sorted((sample_corpus / "bvh").glob("*.bvh"))


def lengthen(src: Path, dst: Path, times: int) -> Path:
    """A longer valid BVH: the motion of `src` repeated `times` times (a slow input for tests)."""
    lines = src.read_text().split("\n")
    i = next(k for k, ln in enumerate(lines) if ln.startswith("Frames:"))
    motion = [ln for ln in lines[i + 2 :] if ln.strip()]
    dst.write_text("\n".join(lines[:i] + [f"Frames: {len(motion) * times}", lines[i + 1]] + motion * times) + "\n")
    return dst


def shard_hashes(out: Path) -> list[str]:
    return [s["sha256"] for s in json.loads((mf.snapshot(Path(out)) / mf.MANIFEST).read_text())["shards"]]


def fresh_build(paths: list[Path], out: Path, **kw) -> list[str]:
    """The shard hashes of a build from scratch (in this process, one worker)."""
    from animgan.pipeline.build import build

    shutil.rmtree(out, ignore_errors=True)
    build(paths, out, progress=False, workers=kw.pop("workers", 1), **kw)
    return shard_hashes(out)
