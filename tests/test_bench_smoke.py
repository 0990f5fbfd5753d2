"""Smoke test of `make bench`: the BVH benchmark runs in quick mode on two small sample-corpus
files, prints its table and writes its JSON.  No assertion on timings, only on their shape."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

# benchmarks/ is a top-level folder, not part of the installed package: make it importable
# when pytest is started as .venv/bin/pytest (python -m pytest puts the cwd on the path already).
# Appended, not prepended, so the repo's folders never shadow an installed module.
if importlib.util.find_spec("benchmarks") is None:
    sys.path.append(str(Path(__file__).resolve().parents[1]))
from benchmarks import bench_bvh  # noqa: E402
from benchmarks import run as bench_run


def _two_small(sample_corpus: Path) -> list[Path]:
    files = sorted(sample_corpus.rglob("*.bvh"), key=lambda p: (p.stat().st_size, p.name))
    if len(files) < 2:
        pytest.skip("the sample corpus has fewer than two BVH files")
    return files[:2]


def _bench(files: list[Path]) -> bench_run.Bench:
    return bench_run.Bench(
        "bvh", lambda quick: bench_bvh.run(quick, files=files), bench_bvh.summarize, bench_bvh.COLUMNS
    )


def _positive(row: dict, key: str) -> bool:
    v = row.get(key)
    return isinstance(v, (int, float)) and v > 0


def test_quick_bench_on_sample_files(sample_corpus, tmp_path, capsys):
    files = _two_small(sample_corpus)
    out = tmp_path / "results" / "bench.json"
    assert bench_run.main(["--quick", "--json", str(out)], benches={"bvh": _bench(files)}) == 0

    doc = json.loads(out.read_text())
    entry = doc["benchmarks"]["bvh"]
    assert doc["quick"] is True and entry["error"] is None
    rows = entry["rows"]
    assert [r["case"] for r in rows] == [f.name for f in files]
    for r in rows:
        for key in ("frames", "clips", "animgan_e2e_fps", "animgan_parse_fps"):
            assert _positive(r, key), (key, r)
        for lib in ("pybvh", "bvhio"):
            if importlib.util.find_spec(lib) is None:
                assert r[f"{lib}_fps"] is None and "not installed" in r[f"{lib}_error"]
            else:  # pybvh refuses rigs with translation channels on every joint: a recorded failure
                assert _positive(r, f"{lib}_fps") or r.get(f"{lib}_error"), (lib, r)
    if importlib.util.find_spec("bvhio") is not None:
        assert all(_positive(r, "bvhio_fps") for r in rows)  # the sample rigs are plain BVH

    totals = entry["summary"]["totals"]
    assert (
        totals["animgan_e2e"]["fps"] > 0
        and totals["animgan_e2e"]["cpu_fps"] > 0
        and totals["animgan_e2e"]["frames"] == sum(r["frames"] for r in rows)
    )
    printed = capsys.readouterr().out
    assert all(f.name in printed for f in files) and "target:" in printed


def test_missing_libraries_are_skipped(sample_corpus, monkeypatch):
    files = _two_small(sample_corpus)[:1]
    monkeypatch.setattr(bench_bvh, "have", lambda module: False)
    monkeypatch.setattr(bench_bvh, "REPEATS", {True: 1, False: 1})
    rows = bench_bvh.run(True, files=files)
    assert _positive(rows[0], "animgan_e2e_fps")
    assert rows[0]["pybvh_error"] == "pybvh not installed" and rows[0]["bvhio_error"] == "bvhio not installed"
    lines = "\n".join(bench_bvh.summarize([{"bench": "bvh", **r} for r in rows])["lines"])
    assert "ratio e2e_over_pybvh: no file where both worked" in lines


def test_file_selection_is_deterministic(tmp_path):
    for name in ("b.bvh", "a.bvh"):
        (tmp_path / "bvh").mkdir(exist_ok=True)
        (tmp_path / "bvh" / name).write_text("x")
    corpus = tmp_path / "corpora" / "c1"
    corpus.mkdir(parents=True)
    for i in range(10):
        (corpus / f"f{i:02d}.bvh").write_text("x")
    (corpus / "f00.json").write_text("{}")
    quick = bench_bvh.select_files(tmp_path, quick=True)
    assert quick == bench_bvh.select_files(tmp_path, quick=True)
    assert [p.name for g, p, n in quick if g == "bvh"] == ["a.bvh", "b.bvh"]
    picked = [p.name for g, p, n in quick if g == "c1"]
    assert len(picked) == bench_bvh.QUICK_PER_CORPUS and picked[0] == "f00.bvh" and picked[-1] == "f09.bvh"
    assert all(n == 10 for g, p, n in quick if g == "c1")
    full = [p.name for g, p, n in bench_bvh.select_files(tmp_path, quick=False) if g == "c1"]
    assert len(full) == (10 if bench_bvh.FULL_PER_CORPUS is None else min(10, bench_bvh.FULL_PER_CORPUS))


def test_runner_discovers_modules_and_survives_a_crash(tmp_path, capsys):
    assert "bvh" in bench_run.discover()

    def boom(quick: bool) -> list[dict]:
        raise RuntimeError("broken benchmark")

    ok = bench_run.Bench("ok", lambda quick: [{"case": "c", "speed_fps": 5.0, "other_fps": None, "other_error": "why"}])
    out = tmp_path / "b.json"
    assert bench_run.main(["--json", str(out)], benches={"boom": bench_run.Bench("boom", boom), "ok": ok}) == 0
    doc = json.loads(out.read_text())
    assert "broken benchmark" in doc["benchmarks"]["boom"]["error"]
    assert doc["benchmarks"]["ok"]["rows"] == [
        {"bench": "ok", "case": "c", "speed_fps": 5.0, "other_fps": None, "other_error": "why"}
    ]
    assert "FAIL(why)" in capsys.readouterr().out
