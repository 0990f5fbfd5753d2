"""Reliability, second round: inputs that change during a build, builds that race on one OUT, stage
outputs that go stale, Ctrl-C, memory bounds, awkward file names, one-line reasons instead of
tracebacks, symlinked and renamed folders.  Concurrency and signals use real processes.

Over 400 lines on purpose: each way the world can change around a build is its own short test,
and they share one set of helpers (`reliability_helpers.py`); split by theme they would not read
better."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from reliability_helpers import cli, cli_popen, fresh_build, lengthen, one_line_failure, sample_bvhs, shard_hashes  # noqa: E402

from animgan.pipeline.build import build  # noqa: E402
from animgan.schemas import manifest as mf  # noqa: E402


def _rows_by_sha(out: Path) -> dict[tuple[str, int], tuple[str, bytes]]:
    t = mf.read_table(out, columns=["source_sha256", "clip_index", "seq_id", "rotations"])
    d = t.to_pydict()
    return {
        (s, c): (i, np.asarray(r, np.float32).tobytes())
        for s, c, i, r in zip(d["source_sha256"], d["clip_index"], d["seq_id"], d["rotations"])
    }


# ------------------------------------------------------------------ 1. inputs rewritten during a build
def test_input_rewritten_during_a_build_never_poisons_the_cache(sample_corpus, tmp_path):
    """20 files swapped atomically between two versions while a build reads them: every row holds
    the motion of the version its content hash names, and once the files are set back a rebuild
    equals a fresh build (before: 6 of 20 parts poisoned, 3 reused for good)."""
    bvhs = sample_bvhs(sample_corpus)
    n = 20
    va, vb, src = tmp_path / "a", tmp_path / "b", tmp_path / "in"
    for d in (va, vb, src):
        d.mkdir()
    for i in range(n):
        shutil.copyfile(bvhs[i % len(bvhs)], va / f"take_{i:02d}.bvh")
        shutil.copyfile(bvhs[(i + 1) % len(bvhs)], vb / f"take_{i:02d}.bvh")
        shutil.copyfile(va / f"take_{i:02d}.bvh", src / f"take_{i:02d}.bvh")
    truth = {**_rows_by_sha(_built(va, tmp_path / "ref_a")), **_rows_by_sha(_built(vb, tmp_path / "ref_b"))}

    stop = threading.Event()

    def swapper():
        rng = random.Random(0)
        while not stop.is_set():
            i = rng.randrange(n)
            version = va if rng.random() < 0.5 else vb
            tmp = src / f".swap_{i:02d}"
            shutil.copyfile(version / f"take_{i:02d}.bvh", tmp)
            os.replace(tmp, src / f"take_{i:02d}.bvh")
            time.sleep(0.001)

    out = tmp_path / "out"
    for _ in range(2):  # two rounds: the second reuses what the first cached
        th = threading.Thread(target=swapper)
        th.start()
        try:
            r = cli("build", src, "-o", out, "--workers", "1", "--stages", "none", "-q")
        finally:
            stop.set()
            th.join()
        stop.clear()
        assert r.returncode == 0, r.stderr
        for key, (seq_id, rot) in _rows_by_sha(out).items():
            assert key in truth, f"a row names content {key[0][:12]} that no version of any file has"
            assert truth[key] == (seq_id, rot), f"row of {key[0][:12]} holds another version's motion"
    for i in range(n):
        shutil.copyfile(va / f"take_{i:02d}.bvh", src / f"take_{i:02d}.bvh")
    assert cli("build", src, "-o", out, "--workers", "1", "--stages", "none", "-q").returncode == 0
    assert shard_hashes(out) == fresh_build([src], tmp_path / "fresh")
    assert cli("validate", out).returncode == 0


def _swapped_during(target: Path, other: bytes):
    """A wrapper for a reader: around its first read of `target` the file is replaced by `other`
    and then set back (os.replace both times), so the file's hash before and after agree."""
    own, done = target.read_bytes(), []

    def put(data: bytes) -> None:
        tmp = target.with_name(".swap")
        tmp.write_bytes(data)
        os.replace(tmp, target)

    def wrap(read):
        def swapping(*args, **kwargs):
            if done or not args or Path(args[0]) != target:
                return read(*args, **kwargs)
            done.append(True)
            put(other)
            try:
                return read(*args, **kwargs)
            finally:
                put(own)

        return swapping

    return wrap, done


@pytest.mark.parametrize("guard", ["both", "source hash only"])
def test_file_rewritten_and_set_back_during_its_read_is_refused(sample_corpus, tmp_path, monkeypatch, guard):
    """The race the swap test above finds now and then, made certain: the input is version A when
    the build hashes it, B while the adapter reads it, and A again when the build hashes it after.
    The BVH adapter names the take by the hash of the bytes it parsed, and the build compares the
    file's inode and times: each guard alone refuses the file, and nothing is cached for it."""
    from animgan.pipeline import ingest as b

    a, other = sample_bvhs(sample_corpus)[:2]
    src = tmp_path / "in"
    src.mkdir()
    target = src / "take.bvh"
    shutil.copyfile(a, target)
    wrap, done = _swapped_during(target, other.read_bytes())
    monkeypatch.setattr(Path, "read_bytes", wrap(Path.read_bytes))
    if guard == "source hash only":
        monkeypatch.setattr(b, "file_stamps", lambda path, adapter: [])
    parts = tmp_path / "parts"
    parts.mkdir()
    res = b.process_input(str(target), b.Settings(), str(parts))
    assert done, "the swap never ran: the test no longer reaches the adapter's read"
    assert res.status == "failed" and "changed while it was being read" in res.error, res
    assert list(parts.iterdir()) == []
    monkeypatch.undo()
    again = b.process_input(str(target), b.Settings(), str(parts))  # set back for good: read it
    assert again.status == "ok" and again.sha256 == res.sha256


def test_file_swapped_during_a_read_by_path_is_refused(sample_corpus, tmp_path, monkeypatch):
    """Readers that open the file by its path (numpy here, like ezc3d and OpenCV) hash it apart from
    what they parse: the build's inode and time comparison is what refuses the file."""
    import numpy

    from animgan.pipeline import ingest as b

    src = tmp_path / "humanml3d"
    shutil.copytree(sample_corpus / "humanml3d", src)
    joints = sorted((src / "new_joints").glob("*.npy"))
    target, other = joints[0], joints[1]
    wrap, done = _swapped_during(target, other.read_bytes())
    monkeypatch.setattr(numpy, "load", wrap(numpy.load))
    res = b.process_input(str(target), b.Settings(), str(tmp_path))
    assert done and res.status == "failed" and "changed while it was being read" in res.error, res


@pytest.mark.parametrize("stamped", ["just now", "long ago"])
def test_a_rewrite_the_stamps_miss_is_caught_by_a_hash_when_they_are_recent(
    sample_corpus, tmp_path, monkeypatch, stamped
):
    """A rewrite in place within the file system's timestamp tick leaves the stamps as they were
    (made certain here: they are replaced by constants).  The build then trusts them only for a
    file last changed well before it was stamped (ingest.RACY_S), and hashes a recent one again
    after the read, refusing it; and what an old one's part holds is the version its name says,
    so the next build, seeing other content, reads the file again."""
    from animgan.core.files import sha256_file
    from animgan.ops import clips as clipops
    from animgan.pipeline import ingest as b

    a, other = sample_bvhs(sample_corpus)[:2]
    target = tmp_path / "take.bvh"
    shutil.copyfile(a, target)
    t = time.time_ns() if stamped == "just now" else 10**9
    monkeypatch.setattr(b, "file_stamps", lambda path, adapter: [(0, 0, 0, t, t)])
    real, done = clipops.take_to_clips, []

    def rewrite_then_cut(*args, **kwargs):  # the adapter has parsed and hashed the file by now
        if not done:
            done.append(True)
            with open(target, "r+b") as f:  # in place: same inode
                f.write(other.read_bytes())
                f.truncate()
        return real(*args, **kwargs)

    monkeypatch.setattr(clipops, "take_to_clips", rewrite_then_cut)
    parts = tmp_path / "parts"
    parts.mkdir()
    res = b.process_input(str(target), b.Settings(), str(parts))
    assert done
    if stamped == "just now":
        assert res.status == "failed" and "changed while it was being read" in res.error, res
        assert list(parts.iterdir()) == []
    else:
        assert res.status == "ok" and res.sha256 == sha256_file(a) != sha256_file(target)
        monkeypatch.undo()
        again = b.process_input(str(target), b.Settings(), str(parts))
        assert again.status == "ok" and again.sha256 == sha256_file(target) and again.part == res.part


def _built(src: Path, out: Path) -> Path:
    build([src], out, progress=False, workers=1)
    return out


def test_edited_sidecar_relabels_the_take(sample_corpus, tmp_path):
    """Labels come from a sidecar beside the file: editing it rebuilds the take (the file's own
    bytes did not change)."""
    src = tmp_path / "in"
    src.mkdir()
    f = sample_bvhs(sample_corpus)[0]
    shutil.copy(f, src / f.name)
    shutil.copy(f.with_suffix(".labels.json"), src / f.with_suffix(".labels.json").name)
    out = tmp_path / "out"
    build([src], out, progress=False, workers=1)
    side = src / f.with_suffix(".labels.json").name
    side.write_text(json.dumps({**json.loads(side.read_text()), "label": "relabelled"}))
    build([src], out, progress=False, workers=1)
    assert set(mf.read_table(out, columns=["label"]).column("label").to_pylist()) == {"relabelled"}
    side.unlink()  # and a removed sidecar too
    build([src], out, progress=False, workers=1)
    assert shard_hashes(out) == fresh_build([src], tmp_path / "fresh")


# ------------------------------------------------------------------ 2. two builds on one OUT
def _slow_inputs(sample_corpus: Path, folder: Path, n: int, times: int = 40) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(sample_bvhs(sample_corpus)[:n]):
        lengthen(f, folder / f"long_{i:02d}.bvh", times)
    return folder


def _wait_for(cond, timeout: float = 60.0) -> None:
    t0 = time.time()
    while not cond():
        if time.time() - t0 > timeout:
            raise AssertionError("timed out waiting")
        time.sleep(0.02)


def test_second_build_is_refused_while_one_holds_out(sample_corpus, tmp_path):
    """A second build of the same OUT exits 75 naming the holder; with --wait it runs after the
    first; a SIGKILLed holder leaves no lock behind.  The result is always a complete set."""
    x = _slow_inputs(sample_corpus, tmp_path / "x", 4)
    y = tmp_path / "y"
    y.mkdir()
    for f in sample_bvhs(sample_corpus)[5:8]:
        shutil.copy(f, y / f.name)
    out = tmp_path / "out"
    lock = out / ".lock"
    first = cli_popen("build", x, "-o", out, "--workers", "1", "--stages", "none", "-q")
    try:
        _wait_for(lambda: lock.is_file() and lock.read_text().strip())
        second = cli("build", y, "-o", out, "--workers", "1", "--stages", "none", "-q")
        assert second.returncode == 75, second.stderr
        assert one_line_failure(second.stderr) and "being built by another process" in second.stderr
        assert f"pid {first.pid}" in second.stderr
        waiting = cli_popen("build", y, "-o", out, "--workers", "1", "--stages", "none", "-q", "--wait")
        assert first.wait(timeout=300) == 0
        assert waiting.wait(timeout=300) == 0, waiting.stderr.read()
    finally:
        for p in (first,):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
    assert shard_hashes(out) == fresh_build([y], tmp_path / "fresh_y")
    assert cli("validate", out).returncode == 0
    # a holder killed outright: the kernel drops its lock, the next build just runs
    killed = cli_popen("build", x, "-o", out, "--workers", "1", "--stages", "none", "-q")
    _wait_for(lambda: lock.read_text().strip())
    os.killpg(killed.pid, signal.SIGKILL)
    killed.wait()
    r = cli("build", x, "-o", out, "--workers", "1", "--stages", "none", "-q")
    assert r.returncode == 0, r.stderr
    assert shard_hashes(out) == fresh_build([x], tmp_path / "fresh_x")


# ------------------------------------------------------------------ 3. stage outputs going stale
def test_stage_outputs_never_outlive_their_ingest_set(sample_corpus, tmp_path):
    from animgan.model.data import read_all
    from animgan.pipeline.stages import StageSettings, run_stages

    many, few = tmp_path / "many", tmp_path / "few"
    many.mkdir()
    few.mkdir()
    for k, f in enumerate(sample_bvhs(sample_corpus)[:8]):
        for d in (many, few) if k < 2 else (many,):
            shutil.copy(f, d / f.name)
            shutil.copy(f.with_suffix(".labels.json"), d / f.with_suffix(".labels.json").name)
    out = tmp_path / "out"
    build([many], out, progress=False, workers=1)
    run_stages(out, StageSettings(), progress=False, only=["negatives"])
    assert (mf.snapshot(out) / "negatives" / mf.MANIFEST).is_file()
    old = tmp_path / "old_negatives"
    shutil.copytree(mf.snapshot(out) / "negatives", old)
    # the next build has fewer inputs and runs no stage: the negatives of the old set go
    assert cli("build", few, "-o", out, "--workers", "1", "--stages", "none", "-q").returncode == 0
    assert not (mf.snapshot(out) / "negatives").exists()
    n_real = mf.read_table(out).num_rows
    assert read_all(out).num_rows == n_real
    assert cli("validate", out).returncode == 0
    # a stage folder from another ingest set (a kill between ingest and stages, a copy): refused
    shutil.copytree(old, mf.snapshot(out) / "negatives")
    r = cli("validate", out)
    assert r.returncode == 1 and "stale" in r.stderr, r.stderr
    with pytest.raises(mf.ManifestError, match="stale"):
        read_all(out)
    # a stage run over the new set replaces it, and everything reads again
    run_stages(out, StageSettings(), progress=False, only=["negatives"])
    assert cli("validate", out).returncode == 0
    assert mf.stage_ingest(mf.snapshot(out) / "negatives") == mf.ingest_id(mf.load(out))
    assert read_all(out).num_rows >= n_real


# ------------------------------------------------------------------ 5. Ctrl-C
def test_ctrl_c_stops_the_build_keeps_its_parts_and_resumes(sample_corpus, tmp_path):
    src = _slow_inputs(sample_corpus, tmp_path / "in", 10, times=60)
    out = tmp_path / "out"
    p = cli_popen("build", src, "-o", out, "--workers", "1", "--stages", "none", "-q")
    try:
        _wait_for(lambda: (out / ".parts").is_dir() and any((out / ".parts").glob("*.part")), timeout=120)
        t0 = time.time()
        os.killpg(p.pid, signal.SIGINT)  # what a terminal sends its foreground job
        rc = p.wait(timeout=60)
        stopped_in = time.time() - t0
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    err = p.stderr.read()
    assert rc == 130, err
    assert one_line_failure(err) and "rerun the same command to resume" in err, err
    assert stopped_in < 15, f"took {stopped_in:.1f} s to stop"
    kept = len(list((out / ".parts").glob("*.part")))  # one file per finished input
    assert 1 <= kept < 10
    assert not list(out.rglob("*.tmp")) and not (mf.snapshot(out) / mf.MANIFEST).exists()
    r = cli("build", src, "-o", out, "--workers", "1", "--stages", "none", "-q")
    assert r.returncode == 0, r.stderr
    assert shard_hashes(out) == fresh_build([src], tmp_path / "fresh", workers=2)


# ------------------------------------------------------------------ 6. memory bound in the worker
def test_an_input_over_its_memory_bound_fails_alone(sample_corpus, tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    lengthen(sample_bvhs(sample_corpus)[0], src / "big.bvh", 80)  # 40x fits since the take is freed before its rows
    small = sample_bvhs(sample_corpus)[1]
    shutil.copy(small, src / small.name)
    m = build([src], tmp_path / "out", progress=False, workers=1, max_memory_mb=40)
    by = {Path(i["path"]).name: i for i in m["inputs"]}
    assert by["big.bvh"]["status"] == "failed"
    assert "out of memory" in by["big.bvh"]["error"] and "over its bound of 40 MB" in by["big.bvh"]["error"]
    assert by[small.name]["status"] == "ok"
    # the default bound (512 MB + 16 x the size) lets the same file through
    m = build([src], tmp_path / "out", progress=False, workers=1)
    assert m["totals"]["failed"] == 0


# ------------------------------------------------------------------ 7. file names
def test_any_file_name_the_os_allows_builds(sample_corpus, tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    a, b = sample_bvhs(sample_corpus)[:2]
    latin1 = os.fsencode(src) + b"/caf\xe9_walk.bvh"
    shutil.copyfile(a, latin1)
    long_name = src / ("x" * 246 + ".bvh")  # 250 bytes: its sidecar's name is too long
    shutil.copyfile(b, long_name)
    (Path(os.fsdecode(os.fsencode(src) + b"/d\xe9g\xe2t.bvh"))).write_bytes(b"not a bvh at all")
    out = tmp_path / "out"
    r = cli("build", src, "-o", out, "--workers", "1", "--stages", "none", env={"PYTHONIOENCODING": "ascii:strict"})
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "d\\xe9g\\xe2t.bvh" in r.stdout  # the refused one, named in escapes
    m = json.loads((mf.snapshot(out) / mf.MANIFEST).read_text())
    assert m["totals"]["ok"] == 2, m["inputs"]
    paths = mf.read_table(out, columns=["source_path"]).column("source_path").to_pylist()
    assert any(p.endswith("caf\\xe9_walk.bvh") for p in paths) and any(p.endswith("x" * 246 + ".bvh") for p in paths)
    assert cli("validate", out).returncode == 0


# ------------------------------------------------------------------ 8. reasons, not tracebacks
def _mount_tmpfs(path: Path, size: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    try:
        return (
            subprocess.run(
                ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, timeout=30
            ).returncode
            == 0
        )
    except (OSError, subprocess.SubprocessError):
        return False


def test_full_disk_and_read_only_output_are_one_line_reasons(sample_corpus, tmp_path, monkeypatch):
    src = tmp_path / "in"
    src.mkdir()
    for f in sample_bvhs(sample_corpus)[:6]:
        shutil.copy(f, src / f.name)
    mnt = tmp_path / "small"
    if not _mount_tmpfs(mnt, "96k"):
        _simulated_full_disk(src, tmp_path, monkeypatch)
        return
    try:
        out = mnt / "out"
        r = cli("build", src, "-o", out, "--workers", "1", "--stages", "none", "-q")
        assert r.returncode == 1, r.stderr
        assert one_line_failure(r.stderr) and "No space left on device" in r.stderr and str(out) in r.stderr, r.stderr
        assert not list(out.rglob("*.tmp")) and not list(out.rglob(".*.tmp"))
        # space freed: the same command finishes the build
        subprocess.run(["mount", "-o", "remount,size=64m", str(mnt)], check=True)
        assert cli("build", src, "-o", out, "--workers", "1", "--stages", "none", "-q").returncode == 0
        assert shard_hashes(out) == fresh_build([src], tmp_path / "fresh")
        # read-only media
        subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
        r = cli("build", src, "-o", out, "--workers", "1", "--stages", "none", "-q")
        assert r.returncode == 2 and one_line_failure(r.stderr) and "read-only file system" in r.stderr, r.stderr
        assert cli("validate", out).returncode == 0  # reading it still works
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _simulated_full_disk(src: Path, tmp_path: Path, monkeypatch) -> None:
    """Where no tmpfs can be mounted: ENOSPC from the first fsync, in the build's own process."""
    import errno

    from animgan.cli import main

    out = tmp_path / "out"

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    assert main(["build", str(src), "-o", str(out), "--workers", "0", "--stages", "none", "-q"]) == 1
    assert not list(out.rglob(".*.tmp"))


def test_output_that_is_a_file_and_odd_input_paths(sample_corpus, tmp_path):
    f = sample_bvhs(sample_corpus)[0]
    r = cli("build", f, "-o", f, "--stages", "none", "-q")
    assert r.returncode == 2 and one_line_failure(r.stderr) and "is not a folder" in r.stderr, r.stderr
    fifo = tmp_path / "pipe.bvh"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    r = cli(
        "build", f, fifo, tmp_path / "missing.bvh", "-o", out, "--workers", "1", "--stages", "none", "-q", timeout=120
    )
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "pipe.bvh: not a regular file (a FIFO)" in r.stdout and "missing.bvh: no such file or folder" in r.stdout
    assert json.loads((mf.snapshot(out) / mf.MANIFEST).read_text())["totals"]["ok"] == 1
    r = cli("build", f, fifo, "-o", tmp_path / "out2", "--stages", "none", "-q", "--strict")
    assert r.returncode == 1


MALFORMED = {
    "not JSON": "{",
    "a list": "[]",
    "shards not a list": '{"schema_version": "1.0", "shards": 5}',
    "a shard without a path": '{"schema_version": "1.0", "shards": [{"rows": 1}]}',
    "rows not a number": '{"schema_version": "1.0", "shards": [{"path": "shards/a.parquet", "rows": "x", "sha256": "%s"}]}'
    % ("0" * 64),
    "no hash": '{"schema_version": "1.0", "shards": [{"path": "shards/a.parquet", "rows": 1}]}',
    "a path outside": '{"schema_version": "1.0", "shards": [{"path": "../../etc/passwd", "rows": 1, "sha256": "%s"}]}'
    % ("0" * 64),
    "totals not an object": '{"schema_version": "1.0", "shards": [], "totals": 3}',
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_manifest_is_one_line_in_every_reader(case, tmp_path):
    from animgan.schemas.shards import SCHEMA_VERSION

    out = tmp_path / "out"
    out.mkdir()
    (mf.snapshot(out) / mf.MANIFEST).write_text(MALFORMED[case].replace('"1.0"', json.dumps(SCHEMA_VERSION)))
    for args in (["validate", out], ["info", out], ["export-bvh", out, "--id", "x", "-o", tmp_path / "x.bvh"]):
        r = cli(*args)
        assert r.returncode == 1, (args, r.stdout, r.stderr)
        assert one_line_failure(r.stderr) and str(out) in r.stderr, (args, r.stderr)


def test_damaged_checkpoint_is_one_line_in_generate(tmp_path):
    torch = pytest.importorskip("torch")
    run = tmp_path / "run"
    run.mkdir()
    good = {"format": "x", "config": {}}
    cases = {"garbage": b"\x00garbage" * 100}
    torch.save(good, run / "whole.pt")
    data = (run / "whole.pt").read_bytes()
    cases["truncated"] = data[: len(data) // 2]
    for name, blob in cases.items():
        (run / "last.pt").write_bytes(blob)
        r = cli("generate", run, "--reference", "x.bvh", "-n", "1", "-o", tmp_path / "gen")
        assert r.returncode != 0 and one_line_failure(r.stderr) and "last.pt" in r.stderr, (name, r.stderr)
    # the right format tag over missing contents
    from animgan.model.checkpoint import CHECKPOINT_FORMAT

    torch.save({"format": CHECKPOINT_FORMAT, "config": {}}, run / "last.pt")
    r = cli("generate", run, "--reference", "x.bvh", "-n", "1", "-o", tmp_path / "gen")
    assert r.returncode != 0 and one_line_failure(r.stderr) and "damaged checkpoint" in r.stderr, r.stderr


# ------------------------------------------------------------------ 9. symlinks and renamed folders
def test_symlinked_subfolders_are_followed_once(sample_corpus, tmp_path):
    src, other = tmp_path / "in", tmp_path / "elsewhere"
    src.mkdir()
    other.mkdir()
    a, b, c = sample_bvhs(sample_corpus)[:3]
    shutil.copy(a, src / a.name)
    shutil.copy(b, other / b.name)
    shutil.copy(c, other / c.name)
    (src / "linked").symlink_to(other, target_is_directory=True)
    (src / "loop").symlink_to(src, target_is_directory=True)  # a cycle ends, not hangs
    # `linked` leaves the root: read only when links are followed (--follow-links; else reported:
    # tests/test_inputs_bounds.py)
    m = build([src], tmp_path / "out", progress=False, workers=1, follow_links=True)
    names = sorted(Path(i["path"]).name for i in m["inputs"])
    assert names == sorted([a.name, b.name, c.name]), names


def test_renamed_input_folder_gives_a_fresh_builds_rows(sample_corpus, tmp_path):
    first = tmp_path / "session_1"
    first.mkdir()
    for f in sample_bvhs(sample_corpus)[:3]:
        shutil.copy(f, first / f.name)
    out = tmp_path / "out"
    build([first], out, progress=False, workers=1)
    renamed = tmp_path / "session_2"
    first.rename(renamed)
    build([renamed], out, progress=False, workers=1)
    paths = mf.read_table(out, columns=["source_path"]).column("source_path").to_pylist()
    assert all("session_2" in p for p in paths)
    assert shard_hashes(out) == fresh_build([renamed], tmp_path / "fresh")
