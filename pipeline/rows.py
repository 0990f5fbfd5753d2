"""Clips <-> Arrow rows.  The stages after ingest read and write shards through these."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from animgan.adapters.base import printable
from animgan.core import skeleton as sk
from animgan.core.motion import Clip, Provenance
from animgan.ops.kinematics import forward_kinematics
from animgan.schemas.shards import SCHEMA, frames_array, schema_for


def derived_id(parents: list[str], operator: str, salt: str | int = 0) -> str:
    """Stable id of a clip made from `parents` by `operator` (same inputs, same id)."""
    key = "|".join(parents) + f"|{operator}|{salt}"
    return hashlib.sha256(key.encode()).hexdigest()[:20]


def _text(s: str | None) -> str | None:
    return None if s is None else printable(s)


def clips_to_table(clips: list[Clip]) -> pa.Table:
    """Rows of `clips`; text from file names is made valid UTF-8 (see adapters.base.printable)."""
    rows: dict[str, list] = {f.name: [] for f in SCHEMA}
    for c in clips:
        p = c.provenance
        jp = forward_kinematics(c.rotations, c.root_position).astype(np.float32)
        values = {
            "seq_id": c.seq_id,
            "source": p.source,
            "dataset": _text(p.dataset),
            "source_path": _text(p.source_path),
            "source_sha256": p.source_sha256,
            "start_time": c.start_time,
            "source_fps": c.source_fps,
            "fps": c.fps,
            "n_frames": c.n_frames,
            "rotations": c.rotations.reshape(c.n_frames, -1),
            "root_position": c.root_position,
            "joint_positions": jp.reshape(c.n_frames, -1),
            "label": _text(p.label),
            "style": _text(p.style),
            "subject": _text(p.subject),
            "split": c.split,
            "kind": c.kind,
            "derived_from": list(c.derived_from),
            "operator": c.operator,
            "clip_index": c.clip_index,
            "n_clips_in_take": c.n_clips_in_take,
            "track": p.track,
            "group_id": p.group_id,
            "text": [printable(t) for t in p.text],
            "tags": [printable(t) for t in p.tags],
            "meta_json": json.dumps(p.meta, sort_keys=True, default=str),
        }
        for k, v in values.items():
            rows[k].append(v)
    arrays = []
    for f in SCHEMA:
        if f.name in ("rotations", "root_position", "joint_positions"):
            arrays.append(frames_column(rows[f.name], f.type.value_type.list_size))
        else:
            arrays.append(pa.array(rows[f.name], type=f.type))
    # the schema metadata records the data set's rate (every clip of a build has the same)
    return pa.Table.from_arrays(arrays, schema=schema_for(clips[0].fps) if clips else SCHEMA)


def frames_column(items: list[np.ndarray], width: int) -> pa.Array:
    """list<fixed_size_list<float32, width>> from per-clip (n, width) arrays, without Python loops
    over frames."""
    lengths = np.array([len(a) for a in items], dtype=np.int32)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    flat = (
        np.concatenate([np.asarray(a, dtype=np.float32).reshape(-1) for a in items])
        if items
        else np.zeros(0, np.float32)
    )
    inner = pa.FixedSizeListArray.from_arrays(pa.array(flat, type=pa.float32()), width)
    return pa.ListArray.from_arrays(pa.array(offsets), inner)


def frames_flat(column: pa.ChunkedArray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """list<fixed_size_list<float32, width>> -> (all frames (F, width) float32, row starts (n+1,))."""
    arr = column.combine_chunks()
    lengths = pc.list_value_length(arr).to_numpy(zero_copy_only=False).astype(np.int64)
    values = arr.flatten().flatten()  # respects slicing, unlike .values
    flat = values.to_numpy(zero_copy_only=False).reshape(-1, width)
    return flat, np.concatenate([[0], np.cumsum(lengths)])


def table_to_clips(table: pa.Table) -> list[Clip]:
    """Rows back to Clip records (rotations float32 (T, 21, 4), root (T, 3))."""
    cols = {n: table.column(n).combine_chunks() for n in table.column_names}
    d = {
        n: cols[n].to_pylist() for n in table.column_names if n not in ("rotations", "root_position", "joint_positions")
    }
    out = []
    for r in range(table.num_rows):
        prov = Provenance(
            source=d["source"][r],
            dataset=d["dataset"][r],
            source_path=d["source_path"][r],
            source_sha256=d["source_sha256"][r],
            label=d["label"][r],
            style=d["style"][r],
            subject=d["subject"][r],
            text=list(d["text"][r] or []),
            tags=list(d["tags"][r] or []),
            meta=json.loads(d["meta_json"][r] or "{}"),
            track=d["track"][r],
            group_id=d["group_id"][r],
        )
        out.append(
            Clip(
                seq_id=d["seq_id"][r],
                rotations=frames_array(cols["rotations"], r, 84).reshape(-1, sk.N_JOINTS, 4),
                root_position=frames_array(cols["root_position"], r, 3),
                start_time=d["start_time"][r],
                clip_index=d["clip_index"][r],
                n_clips_in_take=d["n_clips_in_take"][r],
                source_fps=d["source_fps"][r],
                provenance=prov,
                fps=d["fps"][r],
                kind=d["kind"][r],
                derived_from=list(d["derived_from"][r] or []),
                operator=d["operator"][r],
                split=d["split"][r],
            )
        )
    return out
