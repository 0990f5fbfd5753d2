"""Shards and manifests are checked when read: tampered, truncated, re-schemaed or mis-counted
shards, and manifest paths leaving the data set, are refused with a clear error, never half-read."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import robustness_corpus as rc  # noqa: E402

from animgan.core.files import sha256_file  # noqa: E402
from animgan.pipeline.build import build  # noqa: E402
from animgan.schemas import manifest as mf  # noqa: E402
from animgan.schemas.shards import SCHEMA  # noqa: E402


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("shardsrc")
    good = rc.write_small_corpus(src, seconds=2.0, per_format=1)
    assert good
    out = tmp_path_factory.mktemp("shardout") / "ds"
    build([src], out, workers=1, shard_rows=3, progress=False)
    assert len(mf.load(out)["shards"]) >= 2
    return out


@pytest.fixture
def ds(built, tmp_path) -> Path:
    out = tmp_path / "ds"
    shutil.copytree(built, out)
    return out


def manifest(ds: Path) -> dict:
    return json.loads((mf.snapshot(ds) / mf.MANIFEST).read_text())


def save(ds: Path, m: dict) -> None:
    (mf.snapshot(ds) / mf.MANIFEST).write_text(json.dumps(m))


def shard(ds: Path, k: int = 0) -> Path:
    return mf.snapshot(ds) / manifest(ds)["shards"][k]["path"]


def refused(ds: Path, *words: str) -> str:
    with pytest.raises(mf.ManifestError) as e:
        mf.read_table(ds)
    msg = str(e.value)
    for w in words:
        assert w in msg, msg
    return msg


def test_intact_set_reads(ds):
    t = mf.read_table(ds)
    assert t.num_rows == sum(s["rows"] for s in manifest(ds)["shards"])


@pytest.mark.parametrize("where", [0.0, 0.3, 0.5, 0.9, -1])
def test_flipped_byte_refused(ds, where):
    p = shard(ds, 1)
    b = bytearray(p.read_bytes())
    b[int(where * (len(b) - 1)) if where >= 0 else -1] ^= 0x40
    p.write_bytes(bytes(b))
    refused(ds, p.name, "SHA-256")


@pytest.mark.parametrize("keep", [0.0, 0.1, 0.5, 0.99])
def test_truncated_shard_refused(ds, keep):
    p = shard(ds)
    p.write_bytes(p.read_bytes()[: int(keep * p.stat().st_size)])
    refused(ds, p.name)


@pytest.mark.parametrize("keep", [0.5, 0.99])
def test_truncated_shard_with_fixed_up_hash_refused(ds, keep):
    """Even with a matching hash (a tampered manifest), a cut Parquet file is unreadable, not half-read."""
    p = shard(ds)
    p.write_bytes(p.read_bytes()[: int(keep * p.stat().st_size)])
    m = manifest(ds)
    m["shards"][0]["sha256"] = sha256_file(p)
    save(ds, m)
    refused(ds, p.name, "unreadable")


def test_row_count_mismatch_refused(ds):
    m = manifest(ds)
    m["shards"][0]["rows"] += 1
    save(ds, m)
    refused(ds, "rows, manifest says")


def test_missing_shard_refused(ds):
    p = shard(ds)
    p.unlink()
    refused(ds, p.name, "missing")


@pytest.mark.parametrize(
    "bad", ["../outside.parquet", "/etc/passwd", "shards/../../x.parquet", "shards/../../../etc/passwd"]
)
def test_manifest_path_escape_refused(ds, bad):
    (ds.parent / "outside.parquet").write_bytes(shard(ds).read_bytes())
    m = manifest(ds)
    m["shards"][0]["path"] = bad
    save(ds, m)
    refused(ds, "leaves the data set folder")


def test_symlink_escape_refused(ds, tmp_path):
    outside = tmp_path / "elsewhere.parquet"
    shutil.copyfile(shard(ds), outside)
    link = mf.snapshot(ds) / "shards" / "link.parquet"
    link.symlink_to(outside)
    m = manifest(ds)
    m["shards"][0]["path"] = "shards/link.parquet"
    save(ds, m)
    refused(ds, "leaves the data set folder")


@pytest.mark.parametrize(
    "text", ["", "{", "[]", '{"shards": []', '{"no": "shards"}', '{"schema_version": "99.0", "shards": []}']
)
def test_damaged_manifest_refused(ds, text):
    (mf.snapshot(ds) / mf.MANIFEST).write_text(text)
    refused(ds, "manifest.json")


def _replace_with(ds: Path, table: pa.Table) -> Path:
    """Write `table` over shard 0 and fix the manifest's hash and row count to match (a tamperer's
    or a buggy writer's shard that passes every byte-level check)."""
    p = shard(ds)
    pq.write_table(table, p)
    m = manifest(ds)
    m["shards"][0].update(sha256=sha256_file(p), rows=table.num_rows, bytes=p.stat().st_size)
    save(ds, m)
    return p


def test_wrong_schema_with_fixed_up_hash_refused(ds):
    t = pq.read_table(shard(ds))
    other = pa.table({"seq_id": t.column("seq_id"), "something_else": pa.array(range(t.num_rows))})
    _replace_with(ds, other)
    refused(ds, "schema")


def test_retyped_column_with_fixed_up_hash_refused(ds):
    t = pq.read_table(shard(ds))
    name = t.schema.names[-1]
    k = t.schema.get_field_index(name)
    _replace_with(ds, t.set_column(k, name, pa.array([str(v) for v in t.column(name).to_pylist()])))
    refused(ds, "schema")


def test_wrong_schema_is_what_the_shard_schema_rejects(ds):
    """The check the fix needs exists: the shards' own SCHEMA tells the tampered table apart."""
    t = pq.read_table(shard(ds))
    assert t.schema.equals(SCHEMA, check_metadata=False) or set(t.schema.names) == set(SCHEMA.names)
    other = pa.table({"seq_id": t.column("seq_id"), "something_else": pa.array(range(t.num_rows))})
    assert not other.schema.equals(SCHEMA, check_metadata=False)
