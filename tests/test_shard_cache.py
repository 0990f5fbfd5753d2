"""The shards an assembly wrote, kept between builds (pipeline.shard_cache): a rebuild that would
write the same shards takes them as they are, with the same manifest and statistics; a shard
missing or changed on disk, other rows, another shard size, other code or a damaged record
are never taken: the shards are made again and equal a fresh build's."""

import json
import shutil

import pytest

from animgan.core.files import sha256_file
from animgan.pipeline import outdir, shard_cache, shardio
from animgan.pipeline.build import build
from animgan.pipeline.parts import PARTS
from animgan.schemas import manifest as mf


@pytest.fixture
def encoded(monkeypatch) -> list[str]:
    """The shards each build encoded (their split prefix)."""
    names: list[str] = []
    real = shardio.encode_shard

    def spy(folder, table, prefix, index, split):
        names.append(prefix)
        return real(folder, table, prefix, index, split)

    monkeypatch.setattr(shardio, "encode_shard", spy)
    monkeypatch.setattr("animgan.pipeline.assembly.encode_shard", spy)
    return names


def _outcome(out):
    manifest = json.loads((mf.snapshot(out) / mf.MANIFEST).read_text())
    return manifest["shards"], manifest["statistics"], manifest["split"], manifest["totals"]


def _corpus(sample_corpus, to):
    for name in ("bvh", "joint_csv"):
        shutil.copytree(sample_corpus / name, to / name)
    return to


def test_a_rebuild_of_the_same_rows_takes_the_shards_it_wrote(sample_corpus, tmp_path, encoded):
    src = _corpus(sample_corpus, tmp_path / "in")
    out = tmp_path / "out"
    build([src], out, progress=False, workers=0, shard_rows=4)
    first = _outcome(out)
    assert len(first[0]) >= 3 and len(encoded) == len(first[0]) and (out / PARTS / shard_cache.NAME).is_file()

    encoded.clear()
    build([src], out, progress=False, workers=0, shard_rows=4)
    assert encoded == [] and _outcome(out) == first  # nothing encoded, the same shards and statistics

    # a shard changed on disk (same size), then one gone: made again, as a fresh build makes them
    for damage in ("flip", "unlink"):
        shards = sorted((mf.snapshot(out) / "shards").glob("*.parquet"))  # the current generation's
        if damage == "flip":
            data = bytearray(shards[0].read_bytes())
            data[len(data) // 2] ^= 0x01
            shards[0].write_bytes(bytes(data))
        else:
            shards[1].unlink()
        encoded.clear()
        build([src], out, progress=False, workers=0, shard_rows=4)
        assert len(encoded) == len(first[0]) and _outcome(out) == first
        assert all(sha256_file(mf.snapshot(out) / e["path"]) == e["sha256"] for e in first[0])  # on disk as listed

    # another shard size: other shards, as a fresh build with it writes them
    encoded.clear()
    build([src], out, progress=False, workers=0, shard_rows=3)
    build([src], tmp_path / "fresh", progress=False, workers=0, shard_rows=3)
    assert encoded and _outcome(out)[:2] == _outcome(tmp_path / "fresh")[:2] != first[:2]


def test_other_rows_code_or_a_damaged_record_are_not_taken(sample_corpus, tmp_path, encoded, monkeypatch):
    src = _corpus(sample_corpus, tmp_path / "in")
    out = tmp_path / "out"
    build([src], out, progress=False, workers=0, shard_rows=4)
    first = _outcome(out)
    n = len(encoded)

    kept = out / PARTS / shard_cache.NAME
    data = bytearray(kept.read_bytes())
    data[10] ^= 0x01  # the seal no longer matches
    kept.write_bytes(bytes(data))
    encoded.clear()
    build([src], out, progress=False, workers=0, shard_rows=4)
    assert len(encoded) == n and _outcome(out) == first

    # the same rows under other code (another version of the package): made again
    monkeypatch.setattr(shard_cache, "code_id", lambda: "another")
    encoded.clear()
    build([src], out, progress=False, workers=0, shard_rows=4)
    assert len(encoded) == n and _outcome(out) == first

    # one input's motion changes: its part's seal moves, so its rows are new; the shards equal a
    # fresh build's of the changed inputs
    bvh = sorted((src / "bvh").glob("*.bvh"))[0]
    head, motion = bvh.read_text().split("Frame Time:")
    rows = motion.splitlines()
    for i in range(1, len(rows)):
        v = rows[i].split()
        rows[i] = " ".join(v[:3] + [repr(float(v[3]) + 0.2)] + v[4:])
    bvh.write_text(head + "Frame Time:" + "\n".join(rows) + "\n")
    encoded.clear()
    build([src], out, progress=False, workers=0, shard_rows=4)
    assert encoded and _outcome(out)[0] != first[0]
    build([src], tmp_path / "fresh", progress=False, workers=0, shard_rows=4)
    assert _outcome(out) == _outcome(tmp_path / "fresh")


def test_the_key_names_every_row_and_its_split(sample_corpus, tmp_path):
    """The key moves with a piece's rows, its split, a group link, the rate and the shard size."""
    from animgan.pipeline.row_plan import RowPlan

    src = _corpus(sample_corpus, tmp_path / "in")
    out = tmp_path / "out"
    build([src], out, progress=False, workers=0)
    stems = sorted(p.stem for p in (out / PARTS).glob("*.part"))
    plan = RowPlan(["train", "val"], set(), [], {}, {})
    parts = [(stems[0], 0, "train", (0,)), (stems[1], 1, "val", (0,))]
    base = shard_cache.key(out, parts, plan, 5.0, 256)
    assert base is not None and base == shard_cache.key(out, parts, plan, 5.0, 256)
    others = [
        shard_cache.key(out, [parts[0], (stems[1], 1, "test", (0,))], plan, 5.0, 256),
        shard_cache.key(out, parts[:1], plan, 5.0, 256),
        shard_cache.key(out, parts, RowPlan(["train", "test"], set(), [], {}, {}), 5.0, 256),
        shard_cache.key(out, parts, RowPlan(["train", "val"], set(), [], {1: "dup:x"}, {}), 5.0, 256),
        shard_cache.key(out, parts, plan, 10.0, 256),
        shard_cache.key(out, parts, plan, 5.0, 128),
    ]
    assert len({base, *others}) == 1 + len(others)
    assert shard_cache.key(out, [("no-such-part", 0, "train", (0,))], plan, 5.0, 256) is None


def test_a_build_with_workers_takes_what_one_without_wrote(sample_corpus, tmp_path, monkeypatch):
    """The record does not depend on where the shards were written: shards assembled in this
    process are taken by a rebuild with two workers, and the manifest is the same."""
    src = _corpus(sample_corpus, tmp_path / "in")
    out = tmp_path / "out"
    build([src], out, progress=False, workers=0, shard_rows=4)
    first = _outcome(out)
    taken: list[bool] = []
    real = shard_cache.load

    def spy(*args):
        got = real(*args)
        taken.append(got is not None)
        return got

    monkeypatch.setattr(shard_cache, "load", spy)
    build([src], out, progress=False, workers=2, shard_rows=4)
    assert taken == [True] and _outcome(out) == first


def test_a_record_naming_a_file_outside_the_shards_is_not_taken(sample_corpus, tmp_path):
    """Only OUT/shards/<name> is read back: an entry pointing elsewhere, even at a file with the
    recorded size and SHA-256 and under a valid seal, makes the record unusable."""
    from animgan.core.files import read_sealed, write_sealed

    src = _corpus(sample_corpus, tmp_path / "in")
    out = tmp_path / "out"
    build([src], out, progress=False, workers=0, shard_rows=4)
    kept = out / PARTS / shard_cache.NAME
    doc = json.loads(read_sealed(kept))
    k = doc["key"]
    out = outdir.begin(out)  # where a rebuild reads the record: its staging generation
    assert shard_cache.load(out, k) is not None  # as written: taken
    entry = doc["shards"][0]
    for where in ("../elsewhere.parquet", "shards/../../elsewhere.parquet", "other/shards/x.parquet"):
        target = (out / where).resolve()
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(mf.snapshot(out) / entry["path"], target)
        doc["shards"][0] = {**entry, "path": where}
        write_sealed(kept, json.dumps(doc).encode())
        assert shard_cache.load(out, k) is None, where
