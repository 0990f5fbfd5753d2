"""The shards an assembly wrote, kept with what made them (OUT/.parts/shards.sealed), so a rebuild
that would write the same shards from the same rows takes them as they are: a no-op rebuild of
the 877 shared BVH files spent 1.1 of its 3.3 s reading every part and encoding every shard
again, to find each one already on disk.

The shards are a function of the rows of the parts they are cut from, the row plan and the code,
so the record is kept under exactly those (`key`): each part used, by its stem and the seal its
trailer records (the SHA-256 of its content: pipeline.parts), which rows of it go to which split
in which order (assembly.pieces), every row's split and group link, the rate and shard size, and
the source of the packages that turn rows into shard bytes (core, schemas, pipeline) with the
versions of pyarrow and numpy and the machine type.  Reused only when that key is this build's
and every shard it lists is on disk with its recorded size and SHA-256; the train statistics come
back as the exact sums they were.  Like pairs.sealed, the file is private to the build, written
whole and sealed, and one that cannot be read, fails its seal or is of another key is ignored:
the worst it can cost is the assembly it would have saved.
"""

from __future__ import annotations

import hashlib
import json
import platform
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from animgan import core, pipeline, schemas
from animgan.core.files import read_sealed, sha256_file, write_sealed
from animgan.pipeline.parts import PART_SUFFIX, PARTS, PartError, part_seal
from animgan.pipeline.shardio import SHARDS
from animgan.pipeline.statistics import FEATURES, FeatureStats

if TYPE_CHECKING:
    from animgan.pipeline.row_plan import RowPlan

NAME = "shards.sealed"  # JSON, a newline, its SHA-256 (not a .part: no input's)


@lru_cache(maxsize=1)
def code_id() -> str:
    """The source of every module of the packages that make shard bytes from parts, the versions
    of the libraries that encode them and the machine type, as one SHA-256."""
    h = hashlib.sha256(f"{pa.__version__}\0{np.__version__}\0{platform.machine()}".encode())
    for pkg in (core, schemas, pipeline):
        root = Path(str(pkg.__file__)).parent
        for f in sorted(root.rglob("*.py")):
            h.update(f"\0{f.relative_to(root)}\0".encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def key(
    out: Path, parts: list[tuple[str, int, str, tuple[int, ...]]], plan: RowPlan, fps: float, shard_rows: int
) -> str | None:
    """The key of the shards of `parts` ((part stem, first row, split, kept rows) per piece, in
    assembly order) under `plan`; None when a part's seal cannot be read (its
    shards are made again, and the assembly reports the part)."""
    seals: dict[str, str] = {}
    try:
        for stem, *_ in parts:
            if stem not in seals:
                seals[stem] = part_seal(out / PARTS / f"{stem}{PART_SUFFIX}")
    except (OSError, PartError):
        return None
    doc = {
        "code": code_id(),
        "fps": float(fps),
        "shard_rows": int(shard_rows),
        "pieces": [[stem, seals[stem], first, split, list(keep)] for stem, first, split, keep in parts],
        "split": list(plan.split),
        "linked": sorted((int(k), v) for k, v in plan.linked.items()),
    }
    return hashlib.sha256(json.dumps(doc, separators=(",", ":")).encode()).hexdigest()


def load(out: Path, k: str | None) -> tuple[list[dict], dict] | None:
    """The manifest entries of the shards kept under key `k` and their train statistics' sums
    (FeatureStats.merge takes them), when every shard is on disk as recorded; else None."""
    if k is None:
        return None
    body = read_sealed(out / PARTS / NAME)
    if body is None:
        return None
    try:
        doc = json.loads(body)
        if not isinstance(doc, dict) or doc.get("key") != k:
            return None
        entries, state = doc["shards"], doc["stats"]
        for e in entries:
            where = Path(e["path"]).parts  # shards/<name>, nowhere else
            if len(where) != 2 or where[0] != SHARDS or where[1] in ("", ".", ".."):
                return None
            path = out / e["path"]
            if path.stat().st_size != e["bytes"] or sha256_file(path) != e["sha256"]:
                return None
        arrays = {
            n: (int(state["n"][n]), np.array(state["sum"][n], np.float64), np.array(state["sq"][n], np.float64))
            for n in FEATURES
        }
        if any(a[1].shape != (FEATURES[n][1],) or a[2].shape != (FEATURES[n][1],) for n, a in arrays.items()):
            return None
        sums: dict = {"clips": int(state["clips"]), **arrays}
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return entries, sums


def save(out: Path, k: str | None, entries: list[dict], stats: FeatureStats) -> None:
    """Keep this assembly's shards under `k` (none when there is no key), sealed."""
    if k is None:
        return
    state = {
        "clips": stats.clips,
        "n": dict(stats.n),
        # floats as repr writes them: read back to the bit
        "sum": {n: [float(v) for v in stats.sum[n]] for n in FEATURES},
        "sq": {n: [float(v) for v in stats.sq[n]] for n in FEATURES},
    }
    body = json.dumps({"key": k, "shards": entries, "stats": state}, separators=(",", ":")).encode()
    write_sealed(out / PARTS / NAME, body, sync=False)  # a cache: like a part, not fsynced
