"""The shards of a build, from its parts and its row plan: each split's rows in input order, cut
into shards of at most `shard_rows` (`shards/<split>-NNNNN-<hash>.parquet`), and the train
split's feature statistics.

Where does the work go: in this process, streaming the parts through one ShardWriter per split
(its encoder thread beside); or, with the build's workers (`pool`), one shard per task.  The
shards are cut in advance from the row counts alone (`cut`: exactly where ShardWriter cuts), each
task builds its shard's rows from the parts as the stream would (the same tables, the same
slices, the same concatenation) and writes it, and the statistics of each part's train rows are
summed by the task that holds that piece's first row and added here in input order: the same
files and the same statistics, to the bit (tests/test_build_parallel.py)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from animgan.pipeline import shard_cache
from animgan.pipeline.ingest import InputResult
from animgan.pipeline.row_plan import Pool, RowPlan, link_duplicates, part_table
from animgan.pipeline.shardio import SHARDS, ShardWriter, encode_shard
from animgan.pipeline.statistics import FeatureStats
from animgan.schemas.shards import SPLITS, schema_for

MIN_SHARDS_FOR_WORKERS = 2  # fewer are written here: a task costs a round trip and a part read


@dataclass(frozen=True)
class Piece:
    """The rows of one part that go to one split: part rows `keep` of result `result`, whose
    part holds the build's rows first_row .. first_row + clips - 1."""

    result: int
    first_row: int
    split: str
    keep: tuple[int, ...]


Slice = tuple[int, int, int]  # (piece index, start, rows) of a shard, in order


def pieces(results: list[InputResult], plan: RowPlan) -> list[Piece]:
    """Every part's rows per split, in the stream's order (input order, then SPLITS)."""
    out, row = [], 0
    for k, r in enumerate(results):
        if r.status == "ok" and r.clips:
            for s in SPLITS:
                keep = tuple(j for j in range(r.clips) if row + j not in plan.dropped and plan.split[row + j] == s)
                if keep:
                    out.append(Piece(k, row, s, keep))
            row += r.clips
    return out


def cut(parts: list[Piece], shard_rows: int) -> dict[str, list[list[Slice]]]:
    """Each split's shards as slices of its pieces: where ShardWriter.add cuts the stream."""
    shards: dict[str, list[list[Slice]]] = {s: [] for s in SPLITS}
    pending: dict[str, list[Slice]] = {s: [] for s in SPLITS}
    held = dict.fromkeys(SPLITS, 0)
    for i, p in enumerate(parts):
        start = 0
        while start < len(p.keep):
            take = min(shard_rows - held[p.split], len(p.keep) - start)
            pending[p.split].append((i, start, take))
            held[p.split] += take
            start += take
            if held[p.split] >= shard_rows:
                shards[p.split].append(pending[p.split])
                pending[p.split], held[p.split] = [], 0
    for s in SPLITS:
        if held[s]:
            shards[s].append(pending[s])
    return shards


def _piece_table(out: Path, r: InputResult, p: Piece, plan: RowPlan) -> pa.Table:
    """A piece's rows as the stream adds them: the part, its split column set, kept
    near-duplicates linked, and its kept rows taken."""
    t = part_table(out, r)
    rows = range(p.first_row, p.first_row + t.num_rows)
    at = t.schema.get_field_index("split")
    t = t.set_column(at, t.schema.field(at), pa.array([plan.split[i] for i in rows], pa.string()))
    if any(i in plan.linked for i in rows):  # kept near-duplicates: linked by group_id
        t = link_duplicates(t, rows, plan)
    return t if len(p.keep) == t.num_rows else t.take(pa.array(list(p.keep), pa.int64()))


def assemble_here(
    out: Path, results: list[InputResult], fps: float, shard_rows: int, plan: RowPlan, stats: FeatureStats
) -> list[dict]:
    """The stream, in this process."""
    writers = {s: ShardWriter(out, shard_rows, prefix=s, split=s, fps=fps) for s in SPLITS}
    for p in pieces(results, plan):
        t = _piece_table(out, results[p.result], p, plan)
        writers[p.split].add(t)
        if p.split == "train":
            stats.add(t)
    return [entry for w in writers.values() for entry in w.close()]


def write_shard(
    out: str, split: str, index: int, fps: float, slices: list[Slice], used: dict, plan: RowPlan, stats_of: list[int]
) -> tuple[dict, dict]:
    """One shard, in a worker: its manifest entry, and the statistics sums of the pieces in
    `stats_of` (those whose first row it holds). `used`: piece index -> (result, Piece)."""
    tables = {i: _piece_table(Path(out), used[i][0], used[i][1], plan) for i in dict.fromkeys(i for i, _, _ in slices)}
    rows = pa.concat_tables([tables[i].slice(start, n) for i, start, n in slices])
    table = rows.replace_schema_metadata(schema_for(fps).metadata)
    sums = {i: FeatureStats(fps).sums(tables[i]) for i in stats_of}
    return encode_shard(Path(out), table, split, index, split), sums


def assemble(
    out: Path,
    results: list[InputResult],
    fps: float,
    shard_rows: int,
    plan: RowPlan,
    stats: FeatureStats,
    pool: Pool | None = None,
) -> list[dict]:
    """The build's shards (their manifest entries, SPLITS order), `stats` fed with the train
    split's rows: those an earlier assembly of the same rows wrote, when they are all still there
    (pipeline.shard_cache); else written on `pool`'s workers a shard a task when there are
    MIN_SHARDS_FOR_WORKERS or more, or here."""
    parts = pieces(results, plan)
    key = shard_cache.key(
        out, [(results[p.result].part or "", p.first_row, p.split, p.keep) for p in parts], plan, fps, shard_rows
    )
    kept = shard_cache.load(out, key)
    if kept is not None:
        stats.merge(kept[1])
        return kept[0]
    shards = cut(parts, shard_rows)
    tasks = [(s, k, sl) for s in SPLITS for k, sl in enumerate(shards[s])]
    if pool is None or pool.size < 2 or len(tasks) < MIN_SHARDS_FOR_WORKERS:
        entries = assemble_here(out, results, fps, shard_rows, plan, stats)
    else:
        entries = _on_workers(pool, tasks, parts, out, results, fps, plan, stats)
    shard_cache.save(out, key, entries, stats)
    return entries


def _on_workers(
    pool: Pool,
    tasks: list,
    parts: list[Piece],
    out: Path,
    results: list[InputResult],
    fps: float,
    plan: RowPlan,
    stats: FeatureStats,
) -> list[dict]:
    """The shards of `tasks` ((split, index, slices) each), one a task on `pool`'s workers."""
    (out / SHARDS).mkdir(parents=True, exist_ok=True)
    light = {k: dataclasses.replace(results[k], plan=None, warnings=[], seconds={}) for k in {p.result for p in parts}}
    jobs = []
    for s, k, slices in tasks:
        used = {i: (light[parts[i].result], parts[i]) for i, _, _ in slices}
        first = [i for i, start, _ in slices if start == 0 and s == "train"]
        jobs.append((str(out), s, k, fps, slices, used, plan, first))
    done = pool.map(write_shard, jobs)
    sums = {i: got for _, piece_sums in done for i, got in piece_sums.items()}
    for i, p in enumerate(parts):  # the train pieces' sums, added in the stream's order
        if p.split == "train":
            stats.merge(sums[i])
    return [entry for entry, _ in done]
