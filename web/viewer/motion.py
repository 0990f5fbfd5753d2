"""One clip's frames, read from the shard that holds it: only the row group with its row and only
the columns asked for (the clip table never loads the frame arrays)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from animgan.core import skeleton as sk
from animgan.core.motion import Clip
from animgan.pipeline.rows import table_to_clips
from animgan.schemas.shards import frames_array


def read_row(path: Path, row: int, columns: list[str] | None = None) -> pa.Table:
    """Row `row` of a shard file as a one-row table (of `columns`, or all of them)."""
    with pq.ParquetFile(path) as pf:
        start = 0
        for g in range(pf.metadata.num_row_groups):
            n = pf.metadata.row_group(g).num_rows
            if row < start + n:
                return pf.read_row_group(g, columns=columns).slice(row - start, 1)
            start += n
    raise IndexError(f"{path}: no row {row}")


def motion(path: Path, row: int) -> tuple[np.ndarray, np.ndarray]:
    """A clip's local rotations (T, 21, 4) and root positions (T, 3), float64."""
    t = read_row(path, row, ["rotations", "root_position"])
    rot = frames_array(t.column("rotations"), 0, 4 * sk.N_JOINTS).reshape(-1, sk.N_JOINTS, 4)
    root = frames_array(t.column("root_position"), 0, 3)
    return rot.astype(np.float64), root.astype(np.float64)


def clip(path: Path, row: int) -> Clip:
    """The whole clip record (a generation reference needs its labels and provenance too)."""
    return table_to_clips(read_row(path, row))[0]


def meta(path: Path, row: int) -> dict:
    """A clip's adapter metadata (`meta_json`: the rig mapping, unit, up axis the adapter found)."""
    text = read_row(path, row, ["meta_json"]).column("meta_json")[0].as_py()
    try:
        value = json.loads(text or "{}")
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}
