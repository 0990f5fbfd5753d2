"""The build's whole-build work on its workers: the near-duplicate check in pieces, and shards
encoded beside the assembly.  Neither may change a byte of what a build in one process writes."""

import json
import os

import pytest

from animgan.pipeline import assembly, local_pool, row_plan, shardio
from animgan.pipeline.build import build
from animgan.schemas import manifest as mf


def _not_in(parent: int) -> int:
    """A worker's pid; raises in `parent` itself (so a fallback run there is seen)."""
    if os.getpid() == parent:
        raise RuntimeError("ran in the build's own process")
    return os.getpid()


def _fails_in_workers(parent: int) -> str:
    if os.getpid() != parent:
        raise RuntimeError("a worker failed")
    return "done here"


def test_pieces_run_on_the_workers_and_a_failed_one_is_done_again_here():
    with local_pool.kept_workers(2) as w:
        assert not w.running  # nothing starts until needed
        w.start(2)
        pids = w.map(_not_in, [(os.getpid(),)] * 6)
        assert os.getpid() not in pids and len(set(pids)) >= 1
        assert w.map(_fails_in_workers, [(os.getpid(),)] * 3) == ["done here"] * 3
    assert not w.running


def _report(out):
    return json.loads((mf.snapshot(out) / mf.REPORT).read_text())


def test_near_duplicates_found_in_pieces_are_those_found_in_one_process(sample_corpus, tmp_path, monkeypatch):
    """The sample corpus holds each motion in several formats: the pairs, the splits and the
    shards of a build that checks them in pieces on 2 workers equal a build in one process."""
    one = build([sample_corpus], tmp_path / "one", progress=False, workers=0)
    tasks: list[int] = []
    real = local_pool.Workers.map

    def spy(self, fn, todo):
        tasks.append(len(todo))
        return real(self, fn, todo)

    monkeypatch.setattr(local_pool.Workers, "map", spy)
    monkeypatch.setattr(row_plan, "MIN_JOBS_PER_PIECE", 1)  # the sample's few pairs, in pieces too
    two = build([sample_corpus], tmp_path / "two", progress=False, workers=2)
    assert tasks and tasks[0] == 2 * row_plan.PIECES_PER_WORKER  # it did run in pieces
    pairs = _report(tmp_path / "one")["near_duplicates"]
    assert len(pairs) >= 10 and _report(tmp_path / "two")["near_duplicates"] == pairs
    assert [s["sha256"] for s in two["shards"]] == [s["sha256"] for s in one["shards"]]
    assert two["split"] == one["split"]


def test_shards_written_on_the_workers_are_those_written_here(sample_corpus, tmp_path, monkeypatch):
    """With workers each shard is one task (pipeline.assembly): small shards, so parts straddle
    them, give the same files, manifest entries and train statistics, to the bit, as the stream
    in one process."""
    one = build([sample_corpus], tmp_path / "one", progress=False, workers=0, shard_rows=3)
    shards: list[int] = []
    real = local_pool.Workers.map

    def spy(self, fn, todo):
        if fn is assembly.write_shard:
            shards.append(len(todo))
        return real(self, fn, todo)

    monkeypatch.setattr(local_pool.Workers, "map", spy)
    two = build([sample_corpus], tmp_path / "two", progress=False, workers=2, shard_rows=3)
    assert shards == [len(one["shards"])] and len(one["shards"]) > 8
    assert two["shards"] == one["shards"] and two["statistics"] == one["statistics"]


def test_shards_are_cut_where_the_stream_cuts_them():
    """assembly.cut: each split's rows in order, every shard full but its split's last."""
    sizes = [("train", 3), ("val", 2), ("train", 5), ("train", 1), ("test", 4), ("train", 6), ("val", 1)]
    parts = [assembly.Piece(i, 0, s, tuple(range(n))) for i, (s, n) in enumerate(sizes)]
    shards = assembly.cut(parts, 4)
    for split in ("train", "val", "test"):
        rows = [(i, j) for i, (s, n) in enumerate(sizes) if s == split for j in range(n)]
        got = [[(i, j) for i, start, n in shard for j in range(start, start + n)] for shard in shards[split]]
        assert got == [rows[k : k + 4] for k in range(0, len(rows), 4)]
    assert [len(shards[s]) for s in ("train", "val", "test")] == [4, 1, 1]


def test_a_shard_write_that_fails_fails_the_build(sample_corpus, tmp_path, monkeypatch):
    """Shards are written on a thread: its error (a full disk) still ends the build, with no
    manifest and no temporary left."""

    def full(path, data, **kw):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(shardio, "atomic_write_bytes", full)
    out = tmp_path / "out"
    with pytest.raises(OSError, match="No space left"):
        build([sample_corpus], out, progress=False, workers=0)
    assert not (mf.snapshot(out) / mf.MANIFEST).exists() and not list(out.rglob("*.tmp"))


PROBE = """
import multiprocessing, sys
from animgan.pipeline import fork_server
if sys.argv[1] == "early":
    assert fork_server.start()
ctx = multiprocessing.get_context("forkserver")
with ctx.Pool(1) as pool:  # eval: a builtin, so the worker imports nothing to run it
    print(pool.apply(eval, ("[m in __import__('sys').modules for m in ('animgan.adapters.bvh', 'scipy.signal')]",)))
"""


@pytest.mark.parametrize("how,loaded", [("early", "[True, True]"), ("bare", "[False, False]")])
def test_workers_fork_from_a_server_that_loaded_the_pipeline(how, loaded):
    """`animgan build` starts the fork server first: its workers are born with the adapters
    and scipy's filters imported (a bare server's are not)."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", PROBE, how], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == loaded


def test_the_fork_server_starts_before_numpy_loads():
    """What `animgan build` runs before it starts the fork server (its parser, the split rules)
    loads no numpy, so the server's preload begins ~0.1 s into the command, not after it."""
    import subprocess
    import sys

    probe = (
        "import sys; from animgan.cli import parser; parser('build').parse_args(['build', 'x', '-o', 'y']); "
        "print('numpy' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
