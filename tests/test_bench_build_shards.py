"""The build and shard-read benchmarks' helpers do the work they claim to time (no timings
asserted): distinct copies for the memory runs, a child build that reports its figures, and
readers that read the same clips and frames as the pyarrow ceiling."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/ is not in the package
from animgan.core.files import sha256_file  # noqa: E402
from animgan.pipeline.build import build  # noqa: E402
from animgan.pipeline.inputs import list_inputs  # noqa: E402
from benchmarks import bench_build, bench_shards  # noqa: E402


def _two_formats(sample_corpus: Path, tmp_path: Path) -> Path:
    base = tmp_path / "base"
    for fmt in ("bvh", "ntu"):
        shutil.copytree(sample_corpus / fmt, base / fmt)
        files, _, _ = list_inputs([base / fmt])
        for extra in files[2:]:  # two inputs per format (their sidecars may stay)
            extra.unlink()
    return base


def test_copies_are_distinct_inputs_and_child_reports(sample_corpus, tmp_path):
    base = _two_formats(sample_corpus, tmp_path)
    copies = bench_build.make_copies(base, tmp_path / "x", 3)
    files, _, _ = list_inputs(copies)
    assert len(files) == 3 * len(list_inputs([base])[0])
    assert len({sha256_file(f) for f in files}) == len(files)
    one = bench_build.child_build(copies[:1], tmp_path / "out1", 1)
    three = bench_build.child_build(copies, tmp_path / "out3", 1)
    assert one["failed"] == three["failed"] == three["duplicates"] == 0
    assert three["clips"] == 3 * one["clips"] > 0
    assert three["peak_rss_kb"] >= three["import_rss_kb"] > 0 and three["seconds"] > 0


def test_readers_agree_with_the_pyarrow_ceiling(sample_corpus, tmp_path):
    pytest.importorskip("torch")
    base = _two_formats(sample_corpus, tmp_path)
    build([base], tmp_path / "out", progress=False, workers=1)
    ceiling = bench_shards.pyarrow_ceiling(tmp_path / "out")
    assert ceiling[0] > 0
    assert bench_shards.project_reader(tmp_path / "out") == ceiling
    assert bench_shards.project_reader(tmp_path / "out", verify=False) == ceiling
    assert bench_shards.rows_to_clips(tmp_path / "out") == ceiling
