"""The per-input part of a build (OUT/.parts/<stem>.part): one file holding an input's clips (an
Arrow IPC file) and its record (JSON: the input's result, its identity, and what row planning
needs), sealed by a SHA-256 over both, checked on every read.

A part is a cache: it is renamed into place (a reader sees all of it or none) but not fsynced
(core.files, sync=False), because nothing is trusted before its seal is checked: a part torn by a
power cut, truncated, edited, another input's (the record names its own stem) or of an older
layout (Parquet beside a .json record) is refused, and its input is read again.

Layout: the IPC file | the record | a trailer of the two lengths (u64 LE each), the SHA-256 of the
IPC bytes, the record bytes and the lengths, and MAGIC.  A failure's record has no IPC bytes.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import json
import os
import struct
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from animgan.core.files import atomic_open
from animgan.pipeline import duplicates, pair_cache
from animgan.pipeline.rows import frames_flat

PARTS = ".parts"
# Not named *.parquet or *.arrow: a recursive glob over OUT finds every clip once (in the
# shards), never again in the build's private cache.
PART_SUFFIX = ".part"
MAGIC = b"AGPART02"
_LENGTHS = struct.Struct("<QQ")
_TRAILER = struct.Struct("<QQ32s8s")

# The columns row planning reads of each clip (pipeline.row_plan), besides its fingerprint.
PLAN_FIELDS = ("seq_id", "source", "dataset", "source_path", "subject", "meta_json", "n_frames")


class PartError(ValueError):
    """Not an intact part of this layout."""


def _digest(ipc: bytes | pa.Buffer | memoryview, record: bytes) -> bytes:
    """The seal: SHA-256 of the IPC bytes, the record and their lengths (so a damaged length
    cannot move bytes from one to the other unnoticed)."""
    h = hashlib.sha256(ipc)
    h.update(record)
    h.update(_LENGTHS.pack(len(ipc), len(record)))
    return h.digest()


@functools.lru_cache(maxsize=8)
def _read_back(schema: pa.Schema) -> tuple[pa.Schema, tuple[int, ...]]:
    """The schema a table of `schema` (no metadata) has once read back from Parquet, and the
    columns whose types it renames: pyarrow's type equality ignores the names of list items,
    their text does not."""
    buf = pa.BufferOutputStream()
    pq.write_table(schema.empty_table(), buf)
    back = pq.read_schema(pa.BufferReader(buf.getvalue())).remove_metadata()
    return back, tuple(i for i, (a, b) in enumerate(zip(schema, back)) if str(a.type) != str(b.type))


def parquet_form(table: pa.Table) -> pa.Table:
    """`table` as Parquet gives it back (list items named "element", not "item"), without a copy:
    the form parts had when they were Parquet files, which the shards' bytes depend on."""
    metadata = table.schema.metadata
    schema, renamed = _read_back(table.schema.remove_metadata())
    cols = table.columns
    for i in renamed:
        cols[i] = pa.chunked_array([x.view(schema.field(i).type) for x in cols[i].chunks], schema.field(i).type)
    return pa.Table.from_arrays(cols, schema=schema.with_metadata(metadata))


def write_part(path: Path, table: pa.Table | None, record: dict) -> None:
    """Write `table` (None: no clips; stored in parquet_form) and `record` as one part, renamed
    into place, no fsync."""
    ipc: bytes | pa.Buffer = b""
    if table is not None and table.num_rows:
        table = parquet_form(table)
        sink = pa.BufferOutputStream()
        with pa.ipc.new_file(sink, table.schema) as w:
            w.write_table(table)
        ipc = sink.getvalue()
    rec = json.dumps(record, separators=(",", ":")).encode()
    trailer = _TRAILER.pack(len(ipc), len(rec), _digest(ipc, rec), MAGIC)
    with atomic_open(path, "wb", sync=False) as f:
        f.write(ipc)
        f.write(rec)
        f.write(trailer)


def read_part(path: Path, table: bool = True) -> tuple[dict, pa.Table | None]:
    """(record, clips) of an intact part; clips None when it has none or `table` is False.
    PartError when the file is not a whole part of this layout, OSError when it cannot be read."""
    with pa.OSFile(os.fspath(path)) as f:
        buf = f.read_buffer()
    n_ipc, n_rec, digest = _trailer(path, buf.size, buf.slice(max(buf.size - _TRAILER.size, 0)).to_pybytes())
    body = memoryview(buf)
    rec = body[n_ipc : n_ipc + n_rec].tobytes()
    if _digest(body[:n_ipc], rec) != digest:
        raise PartError(f"{path}: its content does not match its seal")
    try:
        record = json.loads(rec)
    except ValueError:
        raise PartError(f"{path}: its record is not JSON") from None
    if not isinstance(record, dict):
        raise PartError(f"{path}: its record is not an object")
    clips = None
    if table and n_ipc:
        clips = pa.ipc.open_file(pa.BufferReader(buf.slice(0, n_ipc))).read_all()
    return record, clips


def part_seal(path: Path) -> str:
    """The seal a part's trailer records (hex), read without checking it: it names the content
    that was sealed (pipeline.shard_cache keys the shards made from it by it).  PartError when
    the file is not a part of this layout, OSError when it cannot be read."""
    with open(path, "rb") as f:
        size = f.seek(0, os.SEEK_END)
        f.seek(max(size - _TRAILER.size, 0))
        return _trailer(path, size, f.read(_TRAILER.size))[2].hex()


def _trailer(path: Path, size: int, tail: bytes) -> tuple[int, int, bytes]:
    """(IPC length, record length, seal) from the last bytes (`tail`) of a part of `size` bytes;
    PartError when they are not a trailer of this layout that fits the file."""
    if size < _TRAILER.size:
        raise PartError(f"{path}: too short for a part")
    n_ipc, n_rec, digest, magic = _TRAILER.unpack(tail)
    if magic != MAGIC or n_ipc + n_rec + _TRAILER.size != size:
        raise PartError(f"{path}: not a part of this layout, or cut short")
    return n_ipc, n_rec, digest


def plan_info(table: pa.Table) -> dict:
    """What row planning needs of a part's clips, small enough to travel in its result: the
    grouping columns, each clip's near-duplicate fingerprint (float32, base64) and the key its
    checked pairs are kept under (pipeline.pair_cache)."""
    d = table.select(list(PLAN_FIELDS)).to_pydict()
    jp, jps = frames_flat(table.column("joint_positions"), 63)
    root, rs = frames_flat(table.column("root_position"), 3)
    frames = [(jp[jps[i] : jps[i + 1]], root[rs[i] : rs[i + 1]]) for i in range(table.num_rows)]
    prints = [duplicates.fingerprint(j, r).astype("<f4") for j, r in frames]
    width = int(prints[0].size) if prints else 0
    blob = np.concatenate(prints).tobytes() if prints else b""
    keys = [pair_cache.clip_key(j, r) for j, r in frames]  # the check's answers kept under them
    return {**d, "print_width": width, "prints": base64.b64encode(blob).decode("ascii"), "clip_keys": keys}


def plan_prints(info: dict) -> np.ndarray:
    """The fingerprints of plan_info, (clips, width) float32."""
    flat = np.frombuffer(base64.b64decode(info["prints"]), dtype="<f4")
    return flat.reshape(len(info["seq_id"]), info["print_width"] or 0).astype(np.float32)
