"""Shared fixtures: where the public sample data lives (tests that need it skip without it)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _shared() -> Path:
    env = os.environ.get("ANIMGAN_SHARED_DATA")
    if env:
        return Path(env)
    return REPO.parent / "shared" / "data"


SHARED_DATA = _shared()


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """The tests' own cache of trained recognisers (model.evaluate.cache_dir), never the user's."""
    os.environ["ANIMGAN_CACHE"] = str(tmp_path_factory.mktemp("animgan-cache"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"public sample data not present at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def sample_corpus(tmp_path_factory) -> Path:
    """The project's own sample corpus, written once per test session."""
    from animgan.pipeline.sample_corpus import write_corpus

    out = tmp_path_factory.mktemp("sample")
    write_corpus(out, seed=0)
    return out


@pytest.fixture(scope="session")
def corpus(tmp_path_factory):
    """Clips of the sample corpus (BVH only, to stay quick), built through the real pipeline."""
    from animgan.pipeline import rows
    from animgan.pipeline.build import build
    from animgan.pipeline.sample_corpus import write_corpus
    from animgan.schemas import manifest as mf

    d = tmp_path_factory.mktemp("bvh_sample")
    write_corpus(d / "in", seed=0, formats=["bvh"])
    build([d / "in"], d / "out", progress=False, workers=1)
    return rows.table_to_clips(mf.read_table(d / "out"))
