"""Where every clip of a build goes, decided over the whole build before any shard is written:
byte-identical inputs (one take), near-duplicate clips across inputs (left out, or linked by
group_id), and each take group's split (`pipeline.splits`)."""

from __future__ import annotations

import dataclasses
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import pyarrow as pa

from animgan.pipeline import duplicates, pair_cache, splits
from animgan.pipeline.ingest import InputResult
from animgan.pipeline.parts import PART_SUFFIX, PARTS, PLAN_FIELDS, PartError, plan_info, plan_prints, read_part
from animgan.pipeline.rows import frames_flat


def mark_duplicates(results: list[InputResult]) -> None:
    """Byte-identical inputs are one take: the first (in path order) is used, the rest reported."""
    first: dict[str, str] = {}
    for r in results:
        if r.status != "ok":
            continue
        if r.sha256 in first:
            r.status = "duplicate"
            r.error = f"{r.path}: same content as {first[r.sha256]}; its clips come from that file"
            r.clips = r.frames = 0
        else:
            first[r.sha256] = r.path


@dataclass
class RowPlan:
    """What the whole build decides about the rows of the parts, before any shard is written:
    each row's split (pipeline.splits: group-disjoint), and the near-duplicates left out."""

    split: list[str]
    dropped: set[int]
    near_duplicates: list[dict]
    linked: dict[int, str]  # kept near-duplicates (--keep-duplicates): row -> group_id
    summary: dict
    dropped_frames: int = 0


PLAN_COLUMNS = [*PLAN_FIELDS, "source_sha256", "joint_positions", "root_position"]
PIECES_PER_WORKER = 1  # the near-duplicate check's jobs in this many pieces per worker (see _in_pieces)
MIN_JOBS_PER_PIECE = 200  # fewer candidate pairs than this are checked here: a piece costs a round trip


class Pool(Protocol):
    """What the whole-build work (plan_rows, pipeline.assembly) needs of the build's workers
    (pipeline.local_pool.Workers)."""

    size: int

    def map(self, fn: Callable, tasks: list[tuple]) -> list: ...


class _Frames:
    """row -> (joint positions, root) of that clip, read from its input's part (checked to be
    that input's, see part_table); the last few parts are kept, since rows of a part come
    together in the check's order."""

    def __init__(self, out: Path, sources: dict[int, tuple[InputResult, int]]) -> None:
        self.out, self.sources, self.tables = out, sources, OrderedDict[str, pa.Table]()

    def __call__(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        r, i = self.sources[row]
        t = self.tables.get(r.part or "")
        if t is None:
            t = self.tables[r.part or ""] = part_table(self.out, r, columns=["joint_positions", "root_position"])
            if len(self.tables) > 8:
                self.tables.popitem(last=False)
        jp, jps = frames_flat(t.column("joint_positions"), 63)
        root, rs = frames_flat(t.column("root_position"), 3)
        return jp[jps[i] : jps[i + 1]], root[rs[i] : rs[i + 1]]


def check_piece(out: str, sources: dict[int, tuple[InputResult, int]], todo: list) -> list:
    """One piece of the near-duplicate check, in a worker: duplicates.check_all over the parts."""
    return duplicates.check_all(todo, _Frames(Path(out), sources))


def _in_pieces(todo: list, n: int) -> list[list]:
    """`todo` cut into n runs of about equal length, in order.  Runs, not a deal: jobs come
    sorted by their first clip, so a run reads each clip about once (two runs of the 8,906
    jobs of the shared BVH files read 998 clips, against 789 for all in one; four read 1,290,
    which cost more than the finer balance gained: 1.7 against 1.56 s a worker, measured)."""
    step = -(-len(todo) // n)
    return [todo[k : k + step] for k in range(0, len(todo), step)]


def plan_rows(
    out: Path,
    results: list[InputResult],
    rule: str = splits.DEFAULT_RULE,
    keep_duplicates: bool = False,
    pool: Pool | None = None,
) -> RowPlan:
    """Take the parts' grouping columns and fingerprints (in input order: from each result's
    `plan`, which a worker or a cached part's record gives, else from its part), find
    near-duplicates across inputs (the frame-by-frame check in pieces on `pool`'s workers when
    given: the same pairs), and assign each group one split."""
    takes: list[splits.Take] = []
    prints: list[duplicates.Print] = []
    where: list[tuple[int, int]] = []  # global row -> (result index, row in its part)
    ids: list[str] = []
    for k, r in enumerate(results):
        if r.status != "ok" or not r.clips:
            continue
        # a part written before plans had clip keys (pair_cache) gives its plan again from its clips
        d = r.plan
        if d is None or len(d.get("clip_keys") or []) != r.clips:
            d = plan_info(part_table(out, r, columns=PLAN_COLUMNS))
        keys = plan_prints(d)
        if len(keys) != r.clips or len(d["clip_keys"]) != r.clips:
            raise RuntimeError(f"{r.path}: its result plans {len(keys)} clip(s), not {r.clips}")
        for i in range(r.clips):
            meta = splits.meta_of(d["meta_json"][i])
            takes.append(
                splits.take_of(d["source"][i], d["dataset"][i], d["source_path"][i], d["subject"][i], meta, rule)
            )
            prints.append(
                duplicates.Print(
                    len(where),
                    r.sha256,
                    d["n_frames"][i],
                    keys[i],
                    f"{d['source'][i]}\0{d['dataset'][i]}",
                    d["clip_keys"][i],
                )
            )
            where.append((k, i))
            ids.append(d["seq_id"][i])

    light = {k: dataclasses.replace(r, plan=None, warnings=[], seconds={}) for k, r in enumerate(results)}

    def sources(rows) -> dict[int, tuple[InputResult, int]]:
        return {row: (light[where[row][0]], where[row][1]) for row in rows}

    frames = _Frames(out, sources(range(len(where))))

    def run(todo: list) -> list:
        if pool is None or pool.size < 2 or len(todo) < 2 * MIN_JOBS_PER_PIECE:
            return duplicates.check_all(todo, frames)
        pieces = _in_pieces(todo, min(PIECES_PER_WORKER * pool.size, len(todo) // MIN_JOBS_PER_PIECE))
        tasks = [(str(out), sources({row for a, b, _ in piece for row in (a, b)}), piece) for piece in pieces]
        return [answer for got in pool.map(check_piece, tasks) for answer in got]

    # the candidate pairs whose answers an earlier build kept (pair_cache) are not checked again
    todo = duplicates.jobs(prints)
    kept = out / PARTS / pair_cache.NAME
    stored = pair_cache.load(kept, prints, todo)
    missing = [job for job, a in zip(todo, stored) if a is None]
    checked = iter(run(missing) if missing else [])
    answers = [a if a is not None else next(checked) for a in stored]
    if missing or not kept.exists():
        pair_cache.save(kept, prints, todo, answers)
    pairs = duplicates.pairs_of(prints, duplicates.passing(todo, answers))
    split, summary = splits.assign(takes, [(p["a"], p["b"]) for p in pairs])
    first = duplicates.first_of_sets(pairs)
    # Within one collection (same adapter and data set) a near-identical pair is as likely two
    # takes of one gesture by one performer (Bandai-Namco set 2's repeats: 0.5 cm apart) as one
    # take twice: both are kept, in one split group.  Across collections it is the same take
    # arriving twice, and the first is kept unless keep_duplicates.
    same = {row: prints[row].collection == prints[rep].collection for row, rep in first.items()}
    dropped = set() if keep_duplicates else {row for row in first if not same[row]}
    error = {(p["a"], p["b"]): p for p in pairs}
    found = []
    for row, rep in sorted(first.items()):
        p = error.get((rep, row)) or next(q for q in pairs if row in (q["a"], q["b"]))
        found.append(
            {
                "seq_id": ids[row],
                "path": results[where[row][0]].path,
                "same_as_seq_id": ids[rep],
                "same_as_path": results[where[rep][0]].path,
                "pose_error_cm": round(100 * p["pose_m"], 2),
                "root_error_cm": round(100 * p["root_m"], 2),
                "same_collection": same[row],
                "kept": row not in dropped,
                "split": split[row],
            }
        )
    summary["clips"] = dict(Counter(s for i, s in enumerate(split) if i not in dropped))  # as written
    summary = {
        "rule": rule,
        **summary,
        "near_duplicate_clips": len(first),
        "near_duplicates_kept": keep_duplicates,
        "near_duplicates_within_a_collection": sum(same.values()),
    }
    linked = {}
    if keep_duplicates:  # cross-collection copies kept: linked by group_id
        linked = {row: f"dup:{ids[rep]}" for row, rep in first.items() if not same[row]}
        linked.update({first[row]: f"dup:{ids[first[row]]}" for row in linked.copy()})
    return RowPlan(split, dropped, found, linked, summary, sum(prints[i].n_frames for i in dropped))


def link_duplicates(t: pa.Table, rows: range, plan: RowPlan) -> pa.Table:
    """group_id "dup:<first seq_id of the set>" on kept near-duplicates, where the clip is not
    already in an interaction group (the people of one recording)."""
    at = t.schema.get_field_index("group_id")
    old = t.column("group_id").to_pylist()
    new = [plan.linked.get(i) if g is None else g for g, i in zip(old, rows)]
    return t.set_column(at, t.schema.field(at), pa.array(new, pa.string()))


def part_table(out: Path, r: InputResult, columns: list[str] | None = None) -> pa.Table:
    """An input's cached clips, checked to be that input's: an intact part (pipeline.parts) whose
    record names this input's content, each row naming it too."""
    part = out / PARTS / f"{r.part}{PART_SUFFIX}"
    try:
        rec, t = read_part(part)
    except (OSError, PartError) as e:
        raise RuntimeError(f"{part}: cannot be used ({r.path}: {e}); rebuild") from None
    if (
        t is None
        or rec.get("sha256") != r.sha256
        or t.num_rows != r.clips
        or set(t.column("source_sha256").to_pylist()) - {r.sha256}
    ):
        raise RuntimeError(
            f"{part}: does not hold the clips its record says ({r.path}); remove {out / PARTS} and rebuild"
        )
    return t if columns is None else t.select(columns)
