"""`animgan build --executor ray`: the same shards, byte for byte, as a local build; results in
input order; only a Ray started by the build is shut down by it."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from animgan.adapters.base import adapter_for
from animgan.pipeline import executors
from animgan.pipeline.build import build
from animgan.pipeline.ingest import InputResult, Settings
from animgan.pipeline.inputs import list_inputs
from animgan.pipeline.local_pool import run_inputs
from animgan.schemas import manifest as mf

PER_FORMAT = 2


def _small_corpus(sample_corpus: Path) -> list[Path]:
    """The first files of every format of the sample corpus (several adapters, a few seconds)."""
    picked = []
    for folder in sorted(p for p in sample_corpus.iterdir() if p.is_dir()):
        files, _, _ = list_inputs([folder])
        picked += files[:PER_FORMAT]
    assert len({adapter_for(f).name for f in picked}) >= 4, picked
    return picked


def _same_output(a: Path, b: Path) -> None:
    ma, mb = mf.load(a), mf.load(b)
    assert [s["sha256"] for s in ma["shards"]] == [s["sha256"] for s in mb["shards"]]
    assert [i["path"] for i in ma["inputs"]] == [i["path"] for i in mb["inputs"]]
    ta, tb = mf.read_table(a), mf.read_table(b)
    assert ta.column("seq_id").to_pylist() == tb.column("seq_id").to_pylist()
    assert ta.num_rows > 0 and ta.equals(tb)


def test_missing_ray_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'animgan\[ray\]'"):
        executors.run_inputs_ray([], Settings(), tmp_path)


def test_invisible_part_is_reported_as_a_storage_problem(tmp_path):
    r = InputResult(str(tmp_path / "a.bvh"), "0" * 64, "bvh", "ok", clips=1)
    with pytest.raises(RuntimeError, match="shared"):
        executors._check_parts_visible([r], Settings(), tmp_path)


def test_adapter_can_ask_for_an_actor_pool(monkeypatch, sample_corpus):
    bvh_file = next((sample_corpus / "bvh").glob("*.bvh"))
    assert executors.actor_spec(adapter_for(bvh_file)) is None
    monkeypatch.setattr(executors, "_HEAVY", {})
    spec = executors.mark_heavy("bvh", num_cpus=2, gpu=False)
    assert executors.actor_spec(adapter_for(bvh_file)) == spec
    assert executors._pool_size(spec, 10, {"CPU": 5}, use_gpu=False) == 2
    assert executors._pool_size(executors.ActorSpec(), 10, {"CPU": 8, "GPU": 3}, use_gpu=True) == 3


try:  # the tests above run without Ray; those below need it
    import ray
except ImportError:
    ray = None
needs_ray = pytest.mark.skipif(ray is None, reason="ray not installed (pip install 'animgan[ray]')")


@needs_ray
def test_ray_started_here_is_shut_down(sample_corpus, tmp_path):
    if ray.is_initialized():
        pytest.skip("a Ray instance is already running in this process")
    files = _small_corpus(sample_corpus)[:3]
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    local = run_inputs(files, Settings(), tmp_path / "a", workers=1, progress=False)
    remote = executors.run_inputs_ray(files, Settings(), tmp_path / "b", progress=False, num_cpus=2)
    assert not ray.is_initialized()
    assert [r.path for r in remote] == [str(f) for f in files]
    assert [(r.sha256, r.status, r.clips, r.frames) for r in remote] == [
        (r.sha256, r.status, r.clips, r.frames) for r in local
    ]


@pytest.fixture(scope="module")
def ray_2cpu():
    """A caller's Ray (2 CPUs): the build must use it and leave it running."""
    if ray.is_initialized():
        pytest.skip("a Ray instance is already running in this process")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@needs_ray
def test_ray_build_equals_local_build(ray_2cpu, sample_corpus, tmp_path):
    files = _small_corpus(sample_corpus)
    m_local = build(files, tmp_path / "local", progress=False, workers=2)
    m_ray = build(files, tmp_path / "ray", progress=False, executor="ray")
    assert ray_2cpu.is_initialized()  # not ours to shut down
    assert m_ray["totals"] == m_local["totals"] and m_ray["totals"]["failed"] == 0
    _same_output(tmp_path / "local", tmp_path / "ray")


@needs_ray
def test_actor_pool_build_equals_local_build(ray_2cpu, monkeypatch, sample_corpus, tmp_path):
    """Files of a heavy adapter go through actors; the output still matches a local build."""
    files = _small_corpus(sample_corpus)
    monkeypatch.setattr(executors, "_HEAVY", {})
    executors.mark_heavy("bvh", gpu=True)  # no GPU here: CPU-only actors
    assert any(adapter_for(f).name == "bvh" for f in files)
    m_local = build(files, tmp_path / "local", progress=False, workers=1)
    m_ray = build(files, tmp_path / "ray", progress=False, executor="ray")
    assert m_ray["totals"] == m_local["totals"]
    _same_output(tmp_path / "local", tmp_path / "ray")
