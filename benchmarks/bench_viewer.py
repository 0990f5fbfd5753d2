"""The viewer's clip table on a large build: DuckDB page, filter, sort and search queries over a
synthetic 100,000-clip shard set, in milliseconds per query.

The data: a build folder written here with pyarrow (shard schema 2.0, 256 clips a shard, each
clip 2-16 frames: the table never reads frames, so small ones change nothing it measures), with
a manifest like the build's; labels, styles, subjects, data sets, splits and kinds drawn from
realistic vocabularies, captions on a third of the clips, derived clips pointing at real ones.

Cases (best and median of N by wall clock, time.perf_counter):

  open             open_build: the manifest, and each shard's size and footer row count checked
  load             Catalogue(build): read_parquet of the small columns into DuckDB, once at start
  facets           the filter menus' values and counts
  page_first       page 1 (50 rows) in file order; page_deep: page 1,000 (offset 50,000)
  sort_duration    page 1 sorted by duration, descending
  filter_label     one label; filter_three: label + split + kind; duration_range: 10-20 s
  search_word      one caption word; search_words: two words and a filter
  children         the clips made from one clip (list_contains over derived_from)
  api_page         the same as filter_three through the Flask app (parsing, query, JSON)
  ref_python_loop  the reference: filter + sort + page as a Python loop over the rows (what the
                   viewer does not do), on rows already in memory
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from animgan.core.files import sha256_file
from animgan.schemas.shards import SCHEMA_VERSION, schema_for

ROWS = {True: 10_000, False: 100_000}
REPEATS = {True: 5, False: 20}
SHARD_ROWS = 256
COLUMNS = ["case", "rows", "matches", "best_ms", "median_ms"]
WORDS = ["walks", "runs", "jumps", "waves", "turns", "slowly", "forward", "backwards", "left", "right", "kicks", "sits"]


def _frames(n: np.ndarray, width: int, fill: float = 0.0) -> pa.Array:
    """list<fixed_size_list<float32, width>> of n[i] frames each."""
    offsets = np.concatenate([[0], np.cumsum(n)]).astype(np.int32)
    flat = np.full(int(offsets[-1]) * width, fill, np.float32)
    if width == 84:  # identity quaternions: w = 1
        flat.reshape(-1, 4)[:, 0] = 1.0
    return pa.ListArray.from_arrays(pa.array(offsets), pa.FixedSizeListArray.from_arrays(pa.array(flat), width))


def synthetic_rows(start: int, n: int, rng: np.random.Generator, real_ids: list[str]) -> pa.Table:
    """n clip rows of the shard schema, seq_ids start.., small frames."""
    labels = [f"action{k:02d}" for k in range(60)]
    kind = rng.choice(["real", "augmented", "negative"], n, p=[0.9, 0.08, 0.02])
    kind[0] = "real"
    n_frames = rng.integers(2, 17, n)
    ids = [f"{start + i:020x}" for i in range(n)]
    pool = real_ids + [i for i, k in zip(ids, kind) if k == "real"]  # a derived clip's parent is a real clip
    derived = [[] if k == "real" else [pool[rng.integers(len(pool))]] for k in kind]
    text = [[" ".join(["a person", *rng.choice(WORDS, 3)])] if rng.random() < 0.33 else [] for _ in range(n)]
    cols = {
        "seq_id": ids,
        "source": rng.choice(["bvh", "ntu", "smpl", "mmm", "humanml3d"], n).tolist(),
        "dataset": rng.choice(["cmu", "bandai-namco-1", "bandai-namco-2", "ntu120", "amass-CMU", "kit"], n).tolist(),
        "source_path": [f"data/take_{(start + i) // 3:06d}.bvh" for i in range(n)],
        "source_sha256": [f"{(start + i) // 3:064x}" for i in range(n)],
        "start_time": np.zeros(n),
        "source_fps": np.full(n, 120.0),
        "fps": np.full(n, 5.0),
        "n_frames": n_frames.astype(np.int32),
        "rotations": _frames(n_frames, 84),
        "root_position": _frames(n_frames, 3),
        "joint_positions": _frames(n_frames, 63),
        "label": [labels[k] if k < 60 else None for k in rng.integers(0, 63, n)],
        "style": rng.choice(["neutral", "happy", "tired", "angry", "old", "proud", "childlike", "sad"], n).tolist(),
        "subject": [f"S{k:03d}" for k in rng.integers(0, 200, n)],
        "split": rng.choice(["train", "val", "test"], n, p=[0.8, 0.1, 0.1]).tolist(),
        "kind": kind.tolist(),
        "derived_from": derived,
        "operator": [
            None if k == "real" else str(rng.choice(["mutate", "crossover", "mirror", "noise"])) for k in kind
        ],
        "clip_index": np.zeros(n, np.int32),
        "n_clips_in_take": np.ones(n, np.int32),
        "track": np.zeros(n, np.int32),
        "group_id": [None] * n,
        "text": text,
        "tags": [[] for _ in range(n)],
        "meta_json": ["{}"] * n,
    }
    schema = schema_for(5.0)
    return pa.Table.from_arrays([pa.array(cols[f.name], type=f.type) for f in schema], schema=schema)


def write_synthetic(out: Path, rows: int, seed: int = 0, shard_rows: int = SHARD_ROWS) -> Path:
    """A build folder of `rows` synthetic clips: OUT/shards/*.parquet and OUT/manifest.json."""
    rng = np.random.default_rng(seed)
    (out / "shards").mkdir(parents=True, exist_ok=True)
    shards, real_ids = [], []
    for k, start in enumerate(range(0, rows, shard_rows)):
        t = synthetic_rows(start, min(shard_rows, rows - start), rng, real_ids[-5000:])
        real_ids += [
            s for s, kind in zip(t.column("seq_id").to_pylist(), t.column("kind").to_pylist()) if kind == "real"
        ]
        path = out / "shards" / f"train-{k:05d}.parquet"
        pq.write_table(t, path, row_group_size=shard_rows)
        shards.append(
            {
                "path": f"shards/{path.name}",
                "rows": t.num_rows,
                "bytes": path.stat().st_size,
                "sha256": sha256_file(path),
            }
        )
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "settings": {"fps": 5.0, "max_frames": 300, "roots": []},
        "shards": shards,
        "inputs": [],
    }
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


def _timed(fn: Callable[[], object], repeats: int) -> tuple[float, float, object]:
    walls, result = [], None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        result = fn()
        walls.append(time.perf_counter() - t0)
    return min(walls), statistics.median(walls), result


def _python_loop(rows: list[dict], label: str, split: str) -> list[dict]:
    hit = [r for r in rows if r["label"] == label and r["split"] == split and r["kind"] == "real"]
    return sorted(hit, key=lambda r: -r["n_frames"] / r["fps"])[:50]


def run(quick: bool, rows: int | None = None) -> list[dict]:
    from animgan.web.viewer.app import create_app
    from animgan.web.viewer.dataset import open_build
    from animgan.web.viewer.table import Catalogue, Query

    n, reps = rows or ROWS[quick], REPEATS[quick]
    out_rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        out = write_synthetic(Path(tmp) / "big", n)
        best, med, build = _timed(lambda: open_build(out), max(1, reps // 5))
        out_rows.append(
            {
                "case": "open",
                "rows": n,
                "matches": sum(s.rows for s in build.sets),
                "best_ms": best * 1e3,
                "median_ms": med * 1e3,
            }
        )
        best, med, cat = _timed(lambda: Catalogue(build), max(1, reps // 5))
        out_rows.append(
            {"case": "load", "rows": n, "matches": cat.total, "best_ms": best * 1e3, "median_ms": med * 1e3}
        )
        some = cat.query(Query(filters={"kind": ("augmented",)}, size=1)).rows[0]["derived_from"][0]
        three = {"label": ("action07",), "split": ("train",), "kind": ("real",)}
        cases: list[tuple[str, Callable[[], object]]] = [
            ("facets", cat.facets),
            ("page_first", lambda: cat.query(Query())),
            ("page_deep", lambda: cat.query(Query(page=1000))),
            ("sort_duration", lambda: cat.query(Query(sort="duration", descending=True))),
            ("filter_label", lambda: cat.query(Query(filters={"label": ("action07",)}))),
            ("filter_three", lambda: cat.query(Query(filters=three, sort="duration", descending=True))),
            ("duration_range", lambda: cat.query(Query(min_s=1.0, max_s=2.0))),
            ("search_word", lambda: cat.query(Query(search="kicks"))),
            ("search_words", lambda: cat.query(Query(search="slowly left", filters={"split": ("train",)}))),
            ("children", lambda: cat.children(some)),
        ]
        for case, fn in cases:
            best, med, res = _timed(fn, reps)
            matches = res.total if hasattr(res, "total") else len(res) if isinstance(res, list) else None
            out_rows.append(
                {"case": case, "rows": n, "matches": matches, "best_ms": best * 1e3, "median_ms": med * 1e3}
            )
        client = create_app(out).test_client()
        url = "/api/clips?label=action07&split=train&kind=real&sort=duration&order=desc"
        best, med, resp = _timed(lambda: client.get(url), reps)
        out_rows.append(
            {
                "case": "api_page",
                "rows": n,
                "matches": resp.json["total"],
                "best_ms": best * 1e3,
                "median_ms": med * 1e3,
            }
        )
        everything = cat.query(Query(size=500)).rows  # warm
        everything = [r for k in range(0, n, 500) for r in cat.query(Query(page=k // 500, size=500)).rows]
        best, med, res = _timed(lambda: _python_loop(everything, "action07", "train"), max(1, reps // 4))
        out_rows.append(
            {"case": "ref_python_loop", "rows": n, "matches": len(res), "best_ms": best * 1e3, "median_ms": med * 1e3}
        )
    for r in out_rows:
        r["best_ms"], r["median_ms"] = round(r["best_ms"], 2), round(r["median_ms"], 2)
    return out_rows


def summarize(rows: list[dict]) -> dict:
    by = {r["case"]: r for r in rows}
    queries = [r for r in rows if r["case"] not in ("open", "load", "ref_python_loop")]
    worst = max(queries, key=lambda r: r["median_ms"]) if queries else None
    lines = []
    if "load" in by:
        lines.append(
            f"{by['load']['rows']:,} clips: loaded into DuckDB in {by['load']['median_ms'] / 1e3:.2f} s (once, at start)"
        )
    if worst:
        lines.append(f"slowest query: {worst['case']} {worst['median_ms']:.1f} ms median (target: instant, < 100 ms)")
    if "ref_python_loop" in by and "filter_three" in by:
        lines.append(
            f"filter + sort + page: {by['filter_three']['median_ms']:.1f} ms in DuckDB, "
            f"{by['ref_python_loop']['median_ms']:.1f} ms as a Python loop over rows already in memory"
        )
    return {"lines": lines, "slowest_ms": worst["median_ms"] if worst else None}


if __name__ == "__main__":
    import sys

    result = run("--quick" in sys.argv)
    for r in result:
        print(
            f"{r['case']:16s} {r['rows']:>8,} rows  {str(r['matches']):>7s} matches  best {r['best_ms']:8.2f} ms  median {r['median_ms']:8.2f} ms"
        )
    for line in summarize(result)["lines"]:
        print(line)
