"""Writing a set of shards with its manifest: bounded shard size, atomic files, content names."""

from __future__ import annotations

import hashlib
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from animgan.core import skeleton as sk
from animgan.core.files import atomic_write_bytes, atomic_write_json, sha256_file
from animgan.schemas import manifest as mf
from animgan.schemas.shards import DEFAULT_FPS, SCHEMA_VERSION, schema_for

SHARDS = "shards"
# Shards are encoded, hashed and written on one thread beside the caller (Arrow's Parquet writer,
# zstd and hashlib release the GIL), while the caller gathers the next shard's rows; each writer
# lets at most this many of its shards wait there (their tables held in memory).
_ENCODER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="animgan-shards")
IN_FLIGHT = 2


class ShardWriter:
    """Stream tables in; shards of at most `shard_rows` rows come out under `folder/shards/`,
    each written to a temporary name and renamed, named by its content hash."""

    def __init__(
        self,
        folder: Path,
        shard_rows: int = 256,
        prefix: str = "part",
        split: str | None = None,
        fps: float = DEFAULT_FPS,
    ):
        self.folder = Path(folder)
        self.metadata = schema_for(fps).metadata
        self.shard_rows = shard_rows
        self.prefix, self.split = prefix, split
        (self.folder / SHARDS).mkdir(parents=True, exist_ok=True)
        self.pending: list[pa.Table] = []
        self.n_pending = 0
        self.written: list[dict] = []
        self.in_flight: list[Future] = []
        self.flushed = 0

    def add(self, table: pa.Table) -> None:
        start = 0
        while start < table.num_rows:
            take = min(self.shard_rows - self.n_pending, table.num_rows - start)
            self.pending.append(table.slice(start, take))
            self.n_pending += take
            start += take
            if self.n_pending >= self.shard_rows:
                self.flush()

    def flush(self) -> None:
        if not self.n_pending:
            return
        # this version's schema metadata (the skeleton, the rate), whatever cached part the rows came from
        table = pa.concat_tables(self.pending).replace_schema_metadata(self.metadata)
        self.pending, self.n_pending = [], 0
        self.in_flight.append(_ENCODER.submit(encode_shard, self.folder, table, self.prefix, self.flushed, self.split))
        self.flushed += 1
        while len(self.in_flight) > IN_FLIGHT:
            self.written.append(self.in_flight.pop(0).result())

    def close(self) -> list[dict]:
        """Every shard written (an error of any write is raised here); their manifest entries."""
        self.flush()
        while self.in_flight:
            self.written.append(self.in_flight.pop(0).result())
        return self.written


def encode_shard(folder: Path, table: pa.Table, prefix: str, index: int, split: str | None) -> dict:
    """Encode one shard and write it under folder/shards/ (temporary name, rename); its manifest
    entry."""
    buf = pa.BufferOutputStream()
    pq.write_table(table, buf, compression="zstd", row_group_size=64)
    data = buf.getvalue().to_pybytes()
    digest = hashlib.sha256(data).hexdigest()
    name = f"{prefix}-{index:05d}-{digest[:12]}.parquet"
    if not _same_file(folder / SHARDS / name, data, digest):  # a no-op rebuild writes nothing
        atomic_write_bytes(folder / SHARDS / name, data)
    entry = {"path": f"{SHARDS}/{name}", "rows": table.num_rows, "bytes": len(data), "sha256": digest}
    return entry if split is None else {**entry, "split": split}


def _same_file(path: Path, data: bytes, digest: str) -> bool:
    try:
        return path.stat().st_size == len(data) and sha256_file(path) == digest
    except OSError:
        return False


def remove_unlisted(folder: Path, shards: list[dict]) -> None:
    """After the manifest is in place: drop shards it does not list (from older builds)."""
    keep = {Path(s["path"]).name for s in shards}
    for f in (Path(folder) / SHARDS).glob("*"):
        if f.name not in keep:
            f.unlink(missing_ok=True)


def write_shard_set(
    folder: Path, tables: list[pa.Table], extra: dict[str, Any], shard_rows: int = 256, fps: float = DEFAULT_FPS
) -> dict:
    """Write `tables` as one shard set with its manifest (the same format as the build's); `fps`
    is the rate of the data set they were made from."""
    w = ShardWriter(folder, shard_rows, fps=fps)
    for t in tables:
        w.add(t)
    shards = w.close()
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "created_unix": round(time.time(), 3),
        "skeleton": sk.describe(fps),
        "shards": shards,
        "totals": {"clips": sum(s["rows"] for s in shards)},
        **extra,
    }
    atomic_write_json(Path(folder) / mf.MANIFEST, manifest)
    remove_unlisted(folder, shards)
    return manifest
