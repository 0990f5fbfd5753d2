"""Crash safety: SIGKILL the build at random points; a reader never sees a partial shard, and every
rerun ends with the same shards and table as an uninterrupted build, with no temporary left."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import robustness_corpus as rc  # noqa: E402

from animgan.schemas import manifest as mf  # noqa: E402
from animgan.schemas.shards import validate_table  # noqa: E402

KILLS = int(os.environ.get("ROBUSTNESS_KILLS", "6"))
SHARD_ROWS = 3  # several shards from a small corpus, so kills land between shard writes


def build_cmd(src: Path, out: Path, workers: int) -> list[str]:
    code = (
        "import sys; from animgan.pipeline.build import build; "
        f"build([sys.argv[1]], sys.argv[2], workers={workers}, shard_rows={SHARD_ROWS}, progress=False)"
    )
    return [sys.executable, "-c", code, str(src), str(out)]


def run_build(src: Path, out: Path, workers: int = 2, timeout: float = 300) -> None:
    subprocess.run(build_cmd(src, out, workers), check=True, timeout=timeout, capture_output=True)


def killed_build(src: Path, out: Path, after_s: float, workers: int = 2) -> bool:
    """Start a build in its own process group and SIGKILL the whole group (the pool's workers too)
    after `after_s` seconds; True if it was killed before finishing."""
    p = subprocess.Popen(
        build_cmd(src, out, workers), start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        p.wait(timeout=after_s)
        return False
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        return True


def shard_list(out: Path) -> list[tuple[str, str, int]]:
    m = json.loads((mf.snapshot(out) / mf.MANIFEST).read_text())
    return [(s["path"], s["sha256"], s["rows"]) for s in m["shards"]]


def reader_view_is_sound(out: Path) -> str:
    """What a reader sees mid-build: no manifest (a clear ManifestError) or a complete, valid table."""
    try:
        t = mf.read_table(out)
    except mf.ManifestError as e:
        assert "no manifest" in str(e), f"a reader hit a damaged data set: {e}"
        return "no-manifest"
    assert not validate_table(t), validate_table(t)[:3]
    return "complete"


def leftovers(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if p.name.endswith(".tmp")]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("killsrc")
    rc.write_small_corpus(folder, seconds=3.0, per_format=2)
    return folder


@pytest.fixture(scope="module")
def reference(corpus, tmp_path_factory) -> tuple[Path, float]:
    out = tmp_path_factory.mktemp("killref") / "out"
    t0 = time.monotonic()
    run_build(corpus, out)
    return out, time.monotonic() - t0


@pytest.mark.slow
def test_killed_builds_resume_to_the_same_shards(corpus, reference, tmp_path):
    ref, ref_s = reference
    ref_shards = shard_list(ref)
    ref_table = mf.read_table(ref)
    assert len(ref_shards) > 1 and ref_table.num_rows > 0
    rng = random.Random(1234)
    killed, attempts = 0, 0
    scale = 1.0  # halved after a build that finished before its kill: the machine got faster
    for r in range(max(1, KILLS // 2)):
        out = tmp_path / f"out{r}"
        # Kill points spread over a whole build (imports, ingest, assembly, manifest), then a
        # second kill while it resumes from the first one's parts.
        landed = 0
        while landed < 2 and attempts < 6 * KILLS:
            attempts += 1
            got = killed_build(corpus, out, rng.uniform(0.05, 0.95) * ref_s * scale)
            landed += got
            scale = scale if got else scale * 0.5
            reader_view_is_sound(out)
        killed += landed
        run_build(corpus, out)
        assert reader_view_is_sound(out) == "complete"
        assert shard_list(out) == ref_shards
        assert mf.read_table(out).equals(ref_table)
        assert not leftovers(out), leftovers(out)
        listed = {Path(p).name for p, _, _ in ref_shards}
        assert {p.name for p in (mf.snapshot(out) / "shards").iterdir()} == listed  # no orphaned shard stays
    assert killed >= max(1, KILLS // 2), f"only {killed} of {attempts} builds were killed before finishing"


def test_rebuild_over_a_finished_build_changes_nothing(corpus, reference, tmp_path):
    """A rerun of a complete build (all parts cached) rewrites the same shards."""
    ref, _ = reference
    out = tmp_path / "out"
    run_build(corpus, out, workers=1)
    first = shard_list(out)
    run_build(corpus, out, workers=2)
    assert shard_list(out) == first == shard_list(ref)
    assert not leftovers(out)


STALE = {
    "shards": ".train-00000-0123456789ab.parquet.4242.tmp",
    ".parts": ".0abc-def.part.4242.tmp",
    ".": ".manifest.json.4242.tmp",
}


@pytest.fixture(scope="module")
def stale_build(corpus, tmp_path_factory) -> Path:
    """A writer killed between writing its temporary and renaming it leaves `.NAME.PID.tmp`
    (core.files.atomic_write_bytes): plant one in each folder, then complete a build."""
    from animgan.pipeline import outdir

    out = tmp_path_factory.mktemp("stale") / "out"
    run_build(corpus, out, workers=2)
    stage = outdir.begin(out)  # the unpublished generation a killed build leaves
    for where, name in STALE.items():
        folder = out / where if where == ".parts" else stage / where
        folder.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(b"half a file")
    run_build(corpus, out, workers=2)
    return out


def test_stale_shard_and_part_temporaries_are_cleaned(stale_build):
    assert not (stale_build / ".parts" / STALE[".parts"]).exists()
    assert not (mf.snapshot(stale_build) / "shards" / STALE["shards"]).exists()
    assert not (stale_build / mf.GENERATIONS / "staging").exists()  # the rerun published it


def test_stale_manifest_temporary_is_cleaned(stale_build):
    assert not leftovers(stale_build), leftovers(stale_build)
