"""`animgan build`: every input converts or is refused with its reason; resumable, incremental,
atomic, and independent of the worker count."""

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from animgan.cli import main
from animgan.pipeline import pair_cache, shard_cache
from animgan.pipeline.build import build
from animgan.schemas import manifest as mf
from animgan.schemas.shards import check_positions, validate_table


def _bvh_subset(sample_corpus, tmp_path, n=5):
    src = tmp_path / "in"
    src.mkdir()
    for f in sorted((sample_corpus / "bvh").glob("*.bvh"))[:n]:
        shutil.copy(f, src / f.name)
        side = f.with_suffix(".labels.json")
        shutil.copy(side, src / side.name)
    return src


def test_sample_corpus_builds_and_validates(sample_corpus, tmp_path):
    out = tmp_path / "out"
    m = build([sample_corpus], out, progress=False, workers=2)
    assert m["totals"]["failed"] == 0, m["inputs"]
    t = mf.read_table(out)
    assert t.num_rows == m["totals"]["clips"] > 0
    assert validate_table(t) == [] and check_positions(t) == []
    labels = set(t.column("label").to_pylist())
    assert {"walk", "run", "wave", "jump", "squat", "turn"} <= labels
    assert max(t.column("n_frames").to_pylist()) <= 300
    # the 75 s take was split, with start times into the take
    long = [r for r in t.to_pylist() if r["n_clips_in_take"] > 1]
    assert long and sorted({r["start_time"] for r in long})[1] > 0


def test_every_shared_bvh_converts_or_is_refused_with_reason(shared_data, tmp_path):
    out = tmp_path / "out"
    m = build([shared_data / "bvh"], out, progress=False, workers=2)
    by_name = {i["path"].split("/")[-1]: i for i in m["inputs"]}
    assert len(by_name) == len(list((shared_data / "bvh").glob("*.bvh")))
    assert by_name["ganimator_truebones_Elephant_idle1.bvh"]["status"] == "failed"
    assert "not a humanoid" in by_name["ganimator_truebones_Elephant_idle1.bvh"]["error"]
    for name, i in by_name.items():
        if "Elephant" not in name:
            assert i["status"] == "ok" and i["clips"] >= 1, (name, i["error"])
    t = mf.read_table(out)
    assert validate_table(t) == []
    rows = {
        r["source_path"].split("/")[-1]: r
        for r in t.select(["source_path", "label", "style", "subject", "dataset"]).to_pylist()
    }
    assert rows["dataset-1_walk_normal_001.bvh"]["label"] == "walk"
    assert rows["dataset-1_walk_normal_001.bvh"]["style"] == "normal"
    assert rows["xia_angry_13_000.bvh"]["style"] == "angry"
    assert "jump" in rows["cmu_01_01.bvh"]["label"] and rows["cmu_01_01.bvh"]["subject"] == "1"
    report = json.loads((mf.snapshot(out) / "report.json").read_text())
    assert [f["path"].split("/")[-1] for f in report["failures"]] == ["ganimator_truebones_Elephant_idle1.bvh"]


def test_bad_files_are_reported_and_the_rest_built(sample_corpus, tmp_path):
    src = _bvh_subset(sample_corpus, tmp_path, 3)
    good = sorted(src.glob("*.bvh"))[0].read_text()
    (src / "truncated.bvh").write_text(good[: len(good) // 2])
    (src / "garbage.bvh").write_bytes(b"\x00\xff" * 500)
    (src / "empty.bvh").write_bytes(b"")
    m = build([src], tmp_path / "out", progress=False, workers=1)
    errs = {i["path"].split("/")[-1]: i["error"] for i in m["inputs"] if i["status"] != "ok"}
    assert set(errs) == {"truncated.bvh", "garbage.bvh", "empty.bvh"}
    for name, e in errs.items():
        assert name in e
    assert m["totals"]["ok"] == 3 and m["totals"]["clips"] >= 3


def test_unreadable_files_failed_when_named_and_listed_when_found(sample_corpus, tmp_path, capsys):
    """A damaged CSV export in a folder is listed (and printed) as left out; named on its own it
    is a failure with the reason.  A README in the folder is only counted."""
    src = _bvh_subset(sample_corpus, tmp_path, 1)
    bad = src / "export_take3.csv"
    bad.write_text("this is not,a motion\n1,2\n")
    (src / "README.txt").write_text("notes")
    out = tmp_path / "out"
    assert main(["build", str(src), "-o", str(out), "-q", "--workers", "1"]) == 0
    printed = capsys.readouterr().out
    report = json.loads((mf.snapshot(out) / mf.REPORT).read_text())
    sidecar = next(src.glob("*.labels.json")).name
    # the take's label sidecar is read with it (a companion), not left out
    assert sorted(Path(p).name for p in report["ignored"]) == sorted(["README.txt", "export_take3.csv"])
    assert json.loads((mf.snapshot(out) / mf.MANIFEST).read_text())["totals"]["companion_files"] == 1
    assert f"{bad}: no adapter reads this file: its extension is read by" in printed
    assert "optitrack" in printed and "1 .txt" in printed
    assert "README.txt:" not in printed and f"{sidecar}:" not in printed  # counted, not listed

    m = build([bad, src / "README.txt"], tmp_path / "out2", progress=False, workers=1)
    errs = {Path(i["path"]).name: i["error"] for i in m["inputs"]}
    assert m["totals"]["failed"] == 2 and m["totals"]["ignored_files"] == 0
    assert "content is none of theirs" in errs["export_take3.csv"] and str(bad) in errs["export_take3.csv"]
    assert "no adapter takes the extension '.txt'" in errs["README.txt"]


def test_same_output_with_any_worker_count_and_resume(sample_corpus, tmp_path):
    src = _bvh_subset(sample_corpus, tmp_path, 6)
    a = build([src], tmp_path / "a", progress=False, workers=1)
    b = build([src], tmp_path / "b", progress=False, workers=2)
    assert [s["sha256"] for s in a["shards"]] == [s["sha256"] for s in b["shards"]]
    # a rerun reuses every part: no input is processed again, shards identical
    parts = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "a" / ".parts").iterdir()}
    c = build([src], tmp_path / "a", progress=False, workers=1)
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "a" / ".parts").iterdir()} == parts
    assert [s["sha256"] for s in c["shards"]] == [s["sha256"] for s in a["shards"]]


def test_report_says_where_the_reads_spent_their_time(sample_corpus, tmp_path):
    """report.json's timings: CPU by inner step over the inputs read in this build (none on a
    rerun that reuses every part), and each read's overhead outside the inner path."""
    src = _bvh_subset(sample_corpus, tmp_path, 4)
    m = build([src], tmp_path / "a", progress=False, workers=1)
    t = json.loads((mf.snapshot(tmp_path / "a") / "report.json").read_text())["timings"]
    per = t["per_input"]
    assert per["inputs_read"] == m["totals"]["ok"] == 4
    inner = sum(per["cpu_s"][k] for k in ("read", "retarget", "rows", "validate"))
    assert 0 < inner <= per["cpu_s"]["total"]
    assert 0 <= per["outside_inner_ms"]["median"] <= per["outside_inner_ms"]["p90"]
    assert set(t["build"]) and all(v >= 0 for v in t["build"].values())
    build([src], tmp_path / "a", progress=False, workers=1)
    again = json.loads((mf.snapshot(tmp_path / "a") / "report.json").read_text())["timings"]["per_input"]
    assert again == {"inputs_read": 0}


def test_incremental_change_and_removal(sample_corpus, tmp_path):
    src = _bvh_subset(sample_corpus, tmp_path, 4)
    out = tmp_path / "out"
    build([src], out, progress=False, workers=1)
    files = sorted(src.glob("*.bvh"))
    removed, changed = files[0], files[1]
    removed_ids = {r["seq_id"] for r in mf.read_table(out).to_pylist() if r["source_path"] == str(removed)}
    removed.unlink()
    text = changed.read_text().splitlines()
    changed.write_text(
        "\n".join(text[:-10]).replace(
            f"Frames: {len(text) - text.index('MOTION') - 3}", f"Frames: {len(text) - text.index('MOTION') - 13}"
        )
        + "\n"
    )
    m = build([src], out, progress=False, workers=1)
    t = mf.read_table(out)
    assert not removed_ids & set(t.column("seq_id").to_pylist())
    assert m["totals"]["inputs"] == 3 and m["totals"]["failed"] == 0
    assert len(list((out / ".parts").glob("*.part"))) == 3
    assert len(list((mf.snapshot(out) / "shards").glob("*.parquet"))) == len(m["shards"])


def test_no_temporary_files_left_and_shards_bounded(sample_corpus, tmp_path):
    out = tmp_path / "out"
    m = build([sample_corpus], out, progress=False, workers=1, shard_rows=4)
    assert all(s["rows"] <= 4 for s in m["shards"]) and len(m["shards"]) > 1
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    for s in m["shards"]:
        assert pq.read_metadata(mf.snapshot(out) / s["path"]).num_rows == s["rows"]


def test_tampered_shard_is_refused(sample_corpus, tmp_path):
    src = _bvh_subset(sample_corpus, tmp_path, 2)
    out = tmp_path / "out"
    m = build([src], out, progress=False, workers=1)
    shard = mf.snapshot(out) / m["shards"][0]["path"]
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(mf.ManifestError, match="SHA-256"):
        mf.read_table(out)
    assert main(["validate", str(out)]) == 1


def test_manifest_path_escape_is_refused(sample_corpus, tmp_path):
    src = _bvh_subset(sample_corpus, tmp_path, 1)
    out = tmp_path / "out"
    build([src], out, progress=False, workers=1)
    m = json.loads((mf.snapshot(out) / "manifest.json").read_text())
    m["shards"][0]["path"] = "../../etc/passwd"
    (mf.snapshot(out) / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(mf.ManifestError, match="leaves"):
        mf.read_table(out)


def test_cli_build_validate_info_export(sample_corpus, tmp_path, capsys):
    from animgan.formats import bvh as bvh_format
    from animgan.ops import canonical_bvh

    src = _bvh_subset(sample_corpus, tmp_path, 2)
    out = tmp_path / "out"
    assert main(["build", str(src), "-o", str(out), "-q", "--workers", "1"]) == 0
    assert main(["validate", str(out), "--fk"]) == 0
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["clips"] >= 2 and info["by_source"] == {"bvh": info["clips"]}
    t = mf.read_table(out)
    sid = t.column("seq_id")[0].as_py()
    f = tmp_path / "clip.bvh"
    assert main(["export-bvh", str(out), "--id", sid, "-o", str(f)]) == 0
    b = bvh_format.parse(f.read_text())
    assert b.frame_time == pytest.approx(0.2) and b.n_frames == t.column("n_frames")[0].as_py()
    rot, root = canonical_bvh.bvh_to_canonical(b)
    want = np.array(t.column("rotations")[0].as_py(), dtype=np.float64).reshape(-1, 21, 4)
    assert np.abs(np.abs(np.sum(rot * want, -1)) - 1).max() < 1e-5
    assert main(["export-bvh", str(out), "--id", "nope", "-o", str(tmp_path / "other.bvh")]) == 1
    assert main(["validate", str(tmp_path / "missing")]) == 1


def test_identical_inputs_are_one_take(sample_corpus, tmp_path):
    """Byte-identical files (the shared data has one such pair) give one set of clips and a report."""
    src = _bvh_subset(sample_corpus, tmp_path, 2)
    first = sorted(src.glob("*.bvh"))[0]
    shutil.copy(first, src / "zz_copy.bvh")
    m = build([src], tmp_path / "out", progress=False, workers=1)
    dup = [i for i in m["inputs"] if i["status"] == "duplicate"]
    assert [i["path"].split("/")[-1] for i in dup] == ["zz_copy.bvh"]
    assert first.name in dup[0]["error"]
    t = mf.read_table(tmp_path / "out")
    assert validate_table(t) == []
    assert "zz_copy.bvh" not in "".join(t.column("source_path").to_pylist())


def hang_crash_or_read(path: str, settings, parts_dir: str):
    """A stand-in reader for the pool tests (module level, so worker processes can import it):
    hang*.bvh never answers, crash*.bvh kills its worker, crash_once*.bvh only the first time."""
    import os
    import signal
    import time

    from animgan.pipeline.ingest import process_input

    p = Path(path)
    if p.name.startswith("hang"):
        time.sleep(120)
    marker = p.with_suffix(".crashed")
    if p.name.startswith("crash") and not (p.name.startswith("crash_once") and marker.exists()):
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return process_input(path, settings, parts_dir)


def test_hung_and_crashing_inputs_fail_alone(sample_corpus, tmp_path):
    from animgan.pipeline.ingest import Settings
    from animgan.pipeline.local_pool import run_inputs

    src = _bvh_subset(sample_corpus, tmp_path, 1)
    good = next(src.glob("*.bvh"))
    for name in ("hang.bvh", "crash.bvh", "crash_once.bvh"):
        shutil.copy(good, src / name)
    files = [good, src / "hang.bvh", src / "crash.bvh", src / "crash_once.bvh"]
    parts = tmp_path / "parts"
    parts.mkdir()
    res = run_inputs(files, Settings(), parts, workers=2, progress=False, timeout_s=3, work=hang_crash_or_read)
    assert [Path(r.path).name for r in res] == [f.name for f in files]  # input order
    by = {Path(r.path).name: r for r in res}
    assert by[good.name].status == by["crash_once.bvh"].status == "ok"  # retried once
    assert by["hang.bvh"].status == "failed" and "no result after 3 s" in by["hang.bvh"].error
    assert by["crash.bvh"].status == "failed" and "died (killed by SIGKILL" in by["crash.bvh"].error
    assert all(str(src / n) in by[n].error for n in ("hang.bvh", "crash.bvh"))


# ------------------------------------------------------------------ parts: a cache checked by content
def _parts_by_input(out: Path, src: Path) -> dict[str, Path]:
    """Input file name -> its part (the record names the input's content hash)."""
    from animgan.core.files import sha256_file
    from animgan.pipeline.parts import read_part

    by_hash = {sha256_file(f): f.name for f in src.glob("*.bvh")}
    return {by_hash[read_part(p, table=False)[0]["sha256"]]: p for p in (out / ".parts").glob("*.part")}


def test_torn_corrupt_foreign_and_old_parts_are_read_again(sample_corpus, tmp_path, monkeypatch):
    """Parts are written without fsync, so whatever a power cut or a hand leaves in OUT/.parts is
    found by content before use: a truncated part, a record edited in place (still valid JSON),
    another input's part under this one's name and a part of the older layout (Parquet beside a
    .json record) each make exactly that input be read again, and the shards equal a clean
    build's."""
    import struct

    from animgan.pipeline import build as build_mod
    from animgan.pipeline.parts import MAGIC, PartError, read_part

    src = _bvh_subset(sample_corpus, tmp_path, 6)
    out = tmp_path / "out"
    clean = build([src], tmp_path / "clean", progress=False, workers=1)
    build([src], out, progress=False, workers=1)
    parts = _parts_by_input(out, src)
    names = sorted(parts)
    truncated, edited, foreign, old = names[:4]

    data = parts[truncated].read_bytes()
    parts[truncated].write_bytes(data[: len(data) // 2])
    data = bytearray(parts[edited].read_bytes())
    n_ipc, n_rec = struct.unpack("<QQ", data[-56:-40])
    assert data[-8:] == MAGIC
    record = data[n_ipc : n_ipc + n_rec]
    at = record.index(b'"clips":') + len(b'"clips":')
    record[at : at + 1] = b"7" if record[at : at + 1] != b"7" else b"8"  # same length, still JSON
    json.loads(bytes(record))
    data[n_ipc : n_ipc + n_rec] = record
    parts[edited].write_bytes(bytes(data))
    shutil.copyfile(parts[names[4]], parts[foreign])
    table = read_part(parts[old])[1]
    pq.write_table(table, parts[old])  # the layout before: a Parquet part ...
    parts[old].with_suffix(".json").write_text(json.dumps({"sha256": "?", "part": parts[old].stem}))  # ... + record
    for damaged in (truncated, edited):
        with pytest.raises(PartError):
            read_part(parts[damaged])

    reread: list[str] = []
    real = build_mod.run_inputs

    def spy(files, *args, **kwargs):
        reread.extend(Path(f).name for f in files)
        return real(files, *args, **kwargs)

    monkeypatch.setattr(build_mod, "run_inputs", spy)
    m = build([src], out, progress=False, workers=1)
    assert sorted(reread) == sorted([truncated, edited, foreign, old])
    assert [s["sha256"] for s in m["shards"]] == [s["sha256"] for s in clean["shards"]]
    # one part per input, the near-duplicate check's kept answers (pipeline.pair_cache) and the
    # shards' record (pipeline.shard_cache)
    left = sorted(p.name for p in (out / ".parts").iterdir())
    assert left == sorted([*(p.name for p in parts.values()), pair_cache.NAME, shard_cache.NAME])
    for name, p in _parts_by_input(out, src).items():
        assert read_part(p)[1].num_rows >= 1, name  # all intact again
    reread.clear()
    build([src], out, progress=False, workers=1)
    assert reread == []  # and reused from then on


def test_a_part_refuses_every_cut_and_every_flipped_byte(sample_corpus, tmp_path):
    from animgan.pipeline.parts import PartError, read_part

    src = _bvh_subset(sample_corpus, tmp_path, 1)
    build([src], tmp_path / "out", progress=False, workers=0)
    (part,) = (tmp_path / "out" / ".parts").glob("*.part")
    data = part.read_bytes()
    record, table = read_part(part)
    assert record["status"] == "ok" and table.num_rows == record["clips"] >= 1
    bad = tmp_path / "bad.part"
    for cut in [0, 1, 55, 56, *range(57, len(data), max(1, len(data) // 50)), len(data) - 1]:
        bad.write_bytes(data[:cut])
        with pytest.raises(PartError):
            read_part(bad)
    for at in range(0, len(data), max(1, len(data) // 300)):
        flipped = bytearray(data)
        flipped[at] ^= 0x01
        bad.write_bytes(bytes(flipped))
        with pytest.raises(PartError):
            read_part(bad)


def quick_result(path: str, settings, parts_dir: str):
    """A stand-in reader that returns at once (module level, for worker processes)."""
    from animgan.pipeline.ingest import InputResult

    return InputResult(path, "", "?", "ok")


def test_the_pool_holds_a_few_inputs_per_worker_in_flight(tmp_path, monkeypatch):
    """Inputs are handed to the pool a few per worker at a time (not all up front), in order."""
    from animgan.pipeline import local_pool
    from animgan.pipeline.ingest import Settings

    outstanding, peak = set(), [0]

    class Counting(local_pool.ProcessPool):
        def schedule(self, *args, **kwargs):
            fut = super().schedule(*args, **kwargs)
            outstanding.add(fut)
            peak[0] = max(peak[0], len(outstanding))
            fut.add_done_callback(outstanding.discard)
            return fut

    monkeypatch.setattr(local_pool, "ProcessPool", Counting)
    files = [tmp_path / f"in_{i:03d}.bvh" for i in range(40)]
    res = local_pool.run_inputs(files, Settings(), tmp_path, workers=2, progress=False, work=quick_result)
    assert [r.path for r in res] == [str(f) for f in files]
    assert 1 <= peak[0] <= local_pool.IN_FLIGHT_PER_WORKER * 2
