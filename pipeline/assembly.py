"""The shards of a build, from its parts and its row plan: each split's rows in input order, cut
into shards of at most `shard_rows` (`shards/<split>-NNNNN-<hash>.parquet`), and the train
split's feature statistics.

Where does the work go: in this process, streaming the parts through one ShardWriter per split
(its encoder thread beside); or, with the build's workers (`pool`), one shard per task.  The
shards are cut in advance from the row counts alone (`cut`: exactly where ShardWriter cuts), each
task builds its shard's rows from the parts as the stream would (the same tables, the same
slices, the same concatenation) and writes it, and the statistics of each part's train rows are
summed by the task that holds that piece's first row and added here in input order: the same
files and the same statistics, to the bit (tests/test_build_parallel.py).

A label map (`--label-map`, label_map.LabelMap) renames each piece's labels and styles here, after the
parts are read: the parts stay valid whatever the map, and the shard cache is keyed by the map
too, so a changed map writes new shards and an unchanged one takes those it wrote."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from animgan.core.files import read_sealed, write_sealed
from animgan.pipeline import shard_cache
from animgan.pipeline.ingest import InputResult
from animgan.pipeline.label_map import LabelMap
from animgan.pipeline.parts import PARTS
from animgan.pipeline.row_plan import Pool, RowPlan, link_duplicates, part_table
from animgan.pipeline.shardio import SHARDS, ShardWriter, encode_shard
from animgan.pipeline.statistics import FeatureStats
from animgan.schemas.shards import SPLITS, schema_for

MIN_SHARDS_FOR_WORKERS = 2  # fewer are written here: a task costs a round trip and a part read
RENAMED = "renamed.sealed"  # OUT/.parts: the rows a label map renamed in the shards shard_cache keeps
NO_MAP = LabelMap()
Renamed = dict[str, Counter]  # field -> old name -> rows renamed


@dataclass
class Assembled:
    """The shards of a build (manifest entries), whether they were an earlier assembly's
    (shard_cache), and the rows its label map renamed."""

    shards: list[dict]
    reused: bool = False
    renamed: Renamed = field(default_factory=dict)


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
    """A piece's rows as the stream adds them (before any label map): the part, its split column
    set, kept near-duplicates linked, and its kept rows taken."""
    t = part_table(out, r)
    rows = range(p.first_row, p.first_row + t.num_rows)
    at = t.schema.get_field_index("split")
    t = t.set_column(at, t.schema.field(at), pa.array([plan.split[i] for i in rows], pa.string()))
    if any(i in plan.linked for i in rows):  # kept near-duplicates: linked by group_id
        t = link_duplicates(t, rows, plan)
    return t if len(p.keep) == t.num_rows else t.take(pa.array(list(p.keep), pa.int64()))


def _add(total: Renamed, more: Renamed) -> None:
    for f, counts in more.items():
        total.setdefault(f, Counter()).update(counts)


def assemble_here(
    out: Path,
    results: list[InputResult],
    fps: float,
    shard_rows: int,
    plan: RowPlan,
    stats: FeatureStats,
    label_map: LabelMap = NO_MAP,
) -> tuple[list[dict], Renamed]:
    """The stream, in this process."""
    writers = {s: ShardWriter(out, shard_rows, prefix=s, split=s, fps=fps) for s in SPLITS}
    renamed: Renamed = {}
    for p in pieces(results, plan):
        t = _piece_table(out, results[p.result], p, plan)
        if label_map:
            _add(renamed, label_map.counts(t))
            t = label_map.apply(t)
        writers[p.split].add(t)
        if p.split == "train":
            stats.add(t)
    return [entry for w in writers.values() for entry in w.close()], renamed


def write_shard(
    out: str,
    split: str,
    index: int,
    fps: float,
    slices: list[Slice],
    used: dict,
    plan: RowPlan,
    stats_of: list[int],
    label_map: LabelMap = NO_MAP,
) -> tuple[dict, dict, Renamed]:
    """One shard, in a worker: its manifest entry, the statistics sums of the pieces in
    `stats_of` (those whose first row it holds) and the rows of its own the label map renamed.
    `used`: piece index -> (result, Piece)."""
    tables = {i: _piece_table(Path(out), used[i][0], used[i][1], plan) for i in dict.fromkeys(i for i, _, _ in slices)}
    renamed: Renamed = {}
    if label_map:  # counted on this shard's slices only: a piece cut across two shards counts once
        for i, start, n in slices:
            _add(renamed, label_map.counts(tables[i].slice(start, n)))
        tables = {i: label_map.apply(t) for i, t in tables.items()}  # whole pieces, as the stream maps them
    rows = pa.concat_tables([tables[i].slice(start, n) for i, start, n in slices])
    table = rows.replace_schema_metadata(schema_for(fps).metadata)
    sums = {i: FeatureStats(fps).sums(tables[i]) for i in stats_of}
    return encode_shard(Path(out), table, split, index, split), sums, renamed


def assemble(
    out: Path,
    results: list[InputResult],
    fps: float,
    shard_rows: int,
    plan: RowPlan,
    stats: FeatureStats,
    pool: Pool | None = None,
    label_map: LabelMap = NO_MAP,
) -> Assembled:
    """The build's shards (their manifest entries, SPLITS order), `stats` fed with the train
    split's rows, each piece's labels and styles renamed by `label_map`: those an earlier
    assembly of the same rows under the same map wrote, when they are all still there
    (pipeline.shard_cache); else written on `pool`'s workers a shard a task when there are
    MIN_SHARDS_FOR_WORKERS or more, or here."""
    parts = pieces(results, plan)
    key = _mapped_key(
        shard_cache.key(
            out, [(results[p.result].part or "", p.first_row, p.split, p.keep) for p in parts], plan, fps, shard_rows
        ),
        label_map,
    )
    kept = shard_cache.load(out, key)
    renamed = _load_renamed(out, key) if label_map else {}
    if kept is not None and renamed is not None:
        stats.merge(kept[1])
        return Assembled(kept[0], True, renamed)
    shards = cut(parts, shard_rows)
    tasks = [(s, k, sl) for s in SPLITS for k, sl in enumerate(shards[s])]
    if pool is None or pool.size < 2 or len(tasks) < MIN_SHARDS_FOR_WORKERS:
        entries, renamed = assemble_here(out, results, fps, shard_rows, plan, stats, label_map)
    else:
        entries, renamed = _on_workers(pool, tasks, parts, out, results, fps, plan, stats, label_map)
    if label_map:  # before the shards' record: a record without its counts is never taken
        _save_renamed(out, key, renamed)
    shard_cache.save(out, key, entries, stats)
    return Assembled(entries, False, renamed)


def _mapped_key(key: str | None, label_map: LabelMap) -> str | None:
    """The shard cache's key of shards renamed by `label_map` (without one: the key as it was,
    so the shards of a build without a map stay valid)."""
    if key is None or not label_map:
        return key
    return hashlib.sha256(f"{key}\0label map\0{label_map.key()}".encode()).hexdigest()


def _load_renamed(out: Path, key: str | None) -> Renamed | None:
    """The rows renamed in the shards kept under `key`, as recorded beside them; None when not
    recorded (the shards are then written again)."""
    body = read_sealed(out / PARTS / RENAMED)
    try:
        doc = json.loads(body) if body is not None else None
        if not isinstance(doc, dict) or doc.get("key") != key or not isinstance(doc.get("renamed"), dict):
            return None
        return {str(f): Counter({str(k): int(n) for k, n in c.items()}) for f, c in doc["renamed"].items()}
    except (ValueError, TypeError, AttributeError):
        return None


def _save_renamed(out: Path, key: str | None, renamed: Renamed) -> None:
    if key is not None:
        body = json.dumps({"key": key, "renamed": renamed}, sort_keys=True, separators=(",", ":")).encode()
        write_sealed(out / PARTS / RENAMED, body, sync=False)  # a cache, as shards.sealed


def _on_workers(
    pool: Pool,
    tasks: list,
    parts: list[Piece],
    out: Path,
    results: list[InputResult],
    fps: float,
    plan: RowPlan,
    stats: FeatureStats,
    label_map: LabelMap = NO_MAP,
) -> tuple[list[dict], Renamed]:
    """The shards of `tasks` ((split, index, slices) each), one a task on `pool`'s workers."""
    (out / SHARDS).mkdir(parents=True, exist_ok=True)
    light = {k: dataclasses.replace(results[k], plan=None, warnings=[], seconds={}) for k in {p.result for p in parts}}
    jobs = []
    for s, k, slices in tasks:
        used = {i: (light[parts[i].result], parts[i]) for i, _, _ in slices}
        first = [i for i, start, _ in slices if start == 0 and s == "train"]
        jobs.append((str(out), s, k, fps, slices, used, plan, first, label_map))
    done = pool.map(write_shard, jobs)
    sums = {i: got for _, piece_sums, _ in done for i, got in piece_sums.items()}
    for i, p in enumerate(parts):  # the train pieces' sums, added in the stream's order
        if p.split == "train":
            stats.merge(sums[i])
    renamed: Renamed = {}
    for _, _, counts in done:
        _add(renamed, counts)
    return [entry for entry, _, _ in done], renamed
