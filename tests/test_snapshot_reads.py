"""Readers during rebuilds (issue 30, parts 3 and 4): every recipe the README gives (animgan.data,
pandas, polars, DuckDB, Hugging Face `load_dataset`) sees one whole generation of OUT, never a
mix of two and never a missing file, while real `animgan build` processes rewrite OUT again and
again; and a running viewer follows the rebuilds without a 5xx."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import pytest
from reliability_helpers import cli, sample_bvhs

import animgan.data as ad
from animgan.schemas import manifest as mf

REBUILDS = 20


@pytest.fixture(scope="module")
def two_sets(sample_corpus, tmp_path_factory):
    """Two input folders of different takes, and the clips a build of each gives (real, and
    real + negatives) as the reference generations."""
    root = tmp_path_factory.mktemp("snapshots")
    bvhs = sample_bvhs(sample_corpus)
    sets = {"a": bvhs[:7], "b": bvhs[7:16]}
    refs = {}
    for name, files in sets.items():
        (root / name).mkdir()
        for f in files:
            shutil.copy(f, root / name / f.name)
        ref = root / f"ref_{name}"
        r = cli("build", root / name, "-o", ref, "--stages", "negatives", "-q", "--workers", "1")
        assert r.returncode == 0, r.stderr
        t = ad.load(ref, kinds=None, columns=["seq_id", "kind"]).to_pydict()
        real = frozenset(i for i, k in zip(t["seq_id"], t["kind"]) if k == "real")
        refs[name] = (real, frozenset(t["seq_id"]))
        assert len(real) < len(t["seq_id"])  # the stage set is there to be mixed up
    assert refs["a"][0] != refs["b"][0]
    return root, refs


def _rebuild_loop(root: Path, out: Path, n: int, failures: list) -> None:
    for k in range(n):
        src = root / ("a" if k % 2 else "b")
        r = cli("build", src, "-o", out, "--stages", "negatives", "-q", "--workers", "1")
        if r.returncode != 0:
            failures.append(r.stderr)


def _start(root: Path, out: Path, n: int) -> tuple[threading.Thread, list]:
    r = cli("build", root / "a", "-o", out, "--stages", "negatives", "-q", "--workers", "1")
    assert r.returncode == 0, r.stderr
    failures: list = []
    t = threading.Thread(target=_rebuild_loop, args=(root, out, n, failures), daemon=True)
    t.start()
    return t, failures


def _whole(ids: list[str], refs: dict, which: int) -> str | None:
    """The generation ("a" or "b") these ids are exactly, each once; None for a mix."""
    got = frozenset(ids)
    if len(got) != len(ids):
        return None
    return next((name for name, r in refs.items() if r[which] == got), None)


def test_readme_recipes_during_rebuilds_see_only_whole_generations(two_sets, tmp_path, monkeypatch):
    pd = pytest.importorskip("pandas")
    pl = pytest.importorskip("polars")
    duckdb = pytest.importorskip("duckdb")
    datasets = pytest.importorskip("datasets")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    root, refs = two_sets
    out = tmp_path / "out"
    builder, failures = _start(root, out, REBUILDS)
    reads, mixed, errors, seen = 0, [], [], set()

    def check(recipe: str, ids: list[str], which: int) -> None:
        nonlocal reads
        reads += 1
        got = _whole(ids, refs, which)
        if got is None:
            mixed.append((recipe, len(ids), len(set(ids))))
        else:
            seen.add(got)

    k = 0
    while builder.is_alive() or k < 5:
        k += 1
        try:
            snap = ad.snapshot(out)
            check("animgan.data", ad.load(out, kinds=None, columns=["seq_id"]).column("seq_id").to_pylist(), 1)
            check("pandas", pd.read_parquet(f"{snap}/shards", columns=["seq_id"]).seq_id.tolist(), 0)
            check("polars", pl.scan_parquet(f"{snap}/**/*.parquet").select("seq_id").collect()["seq_id"].to_list(), 1)
            ids = duckdb.sql(f"SELECT seq_id FROM read_parquet('{snap}/**/*.parquet')").fetchall()
            check("duckdb", [i for (i,) in ids], 1)
            if k % 8 == 1:  # load_dataset is the slowest reader: a sample of the loop
                ds = datasets.load_dataset(str(out), cache_dir=str(tmp_path / f"hf{k}"))
                check("datasets", [i for split in ds.values() for i in split["seq_id"]], 0)
        except Exception as e:  # a missing file, a refused read: each is a failure of the contract
            errors.append(f"{type(e).__name__}: {e}")
    builder.join()
    assert not failures, failures[:3]
    assert not errors, errors[:5]
    assert not mixed, mixed[:5]
    assert seen == {"a", "b"} and reads > 5 * REBUILDS // 2, (seen, reads)  # the reads did interleave


def test_the_viewer_follows_rebuilds_without_a_server_error(two_sets, tmp_path):
    from animgan.web.viewer.app import create_app

    root, refs = two_sets
    out = tmp_path / "out"
    builder, failures = _start(root, out, 6)
    client = create_app(out).test_client()
    statuses: dict[int, int] = {}
    generations = set()
    while builder.is_alive():
        page = client.get("/api/clips?size=50")
        statuses[page.status_code] = statuses.get(page.status_code, 0) + 1
        generations.add(page.headers.get("X-Animgan-Generation"))
        for row in page.get_json().get("rows", [])[:6] if page.status_code == 200 else []:
            r = client.get(f"/api/clip/{row['seq_id']}/motion")
            statuses[r.status_code] = statuses.get(r.status_code, 0) + 1
    builder.join()
    assert not failures, failures[:3]
    assert not [s for s in statuses if s >= 500], statuses
    assert len(generations) > 2, generations  # it did follow them
    info = client.get("/api/info").get_json()
    assert info["generation"] == mf.generation(out)
    assert info["clips"] == len(ad.load(out, kinds=None, columns=["seq_id"]))
