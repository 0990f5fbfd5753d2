"""Memory is bounded by cheap checks made before the expensive work.

* A CSV data line too long (or with too many cells) for the columns its header names is refused
  before it is split or parsed (Motive, Vicon Nexus, joint CSV); so is an oversized header row.
* A shard whose hash matches the manifest (re-hashed after tampering) but whose footer says it
  decodes to more than its rows can hold, or to another row count, is refused before decoding.
* Valid long inputs (a BVH, a Motive CSV) go through the per-input path (read, clips, rows) within
  a small multiple of their size (they took 14x and 9x).

Peaks are measured in a child process: its VmHWM (peak RSS) less its RSS after the imports (not
ru_maxrss, which after exec also counts the forking parent's, pytest's, peak).  Every file is made
here from the project's own writers; nothing is committed as data.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import robustness_corpus as rc  # noqa: E402

from animgan.adapters import csv_text as ct  # noqa: E402
from animgan.adapters.base import AdapterError, adapter_for  # noqa: E402
from animgan.core.files import sha256_file  # noqa: E402
from animgan.core.units import LENGTH_UNITS
from animgan.formats import bvh as bvh_format
from animgan.pipeline.samples import bvh as bvh_samples  # noqa: E402
from animgan.pipeline.samples import joint_csv as joint_csv_samples  # noqa: E402
from animgan.pipeline.samples import optitrack as optitrack_samples  # noqa: E402
from animgan.pipeline.samples import vicon as vicon_samples  # noqa: E402
from animgan.schemas import manifest as mf  # noqa: E402

MB = 10**6
HUGE_ROW_BYTES = 64 * MB

# The per-input path in a fresh interpreter: its peak above the RSS it has after the imports.
_CHILD = r"""
import json, os, sys, time
from pathlib import Path
from animgan.adapters.base import AdapterError, adapter_for
from animgan.ops.clips import take_to_clips
from animgan.pipeline.rows import clips_to_table

def rss():
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

def peak_rss():
    return next(int(ln.split()[1]) * 1024 for ln in open("/proc/self/status") if ln.startswith("VmHWM:"))

path = Path(sys.argv[1])
adapter = adapter_for(path)
base, t0 = rss(), time.perf_counter()
try:
    clips = [c for take in adapter.read(path) for c in take_to_clips(take)]
    out = {"rows": clips_to_table(clips).num_rows}
except AdapterError as e:
    out = {"error": str(e)}
out.update(adapter=adapter.name, seconds=time.perf_counter() - t0,
           peak=peak_rss() - base)
print(json.dumps(out))
"""


def run_child(path: Path) -> dict:
    done = subprocess.run([sys.executable, "-c", _CHILD, str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def motion():
    return rc.small_motions(2.0)[3]  # 2 s at 120 fps


# ----------------------------------------------------------------------------- CSV files
def motive_text(m) -> tuple[str, int, int]:
    """(text, 0-based first data line, columns the header names)."""
    text = optitrack_samples.format_motive(m)
    lines = text.split("\n")
    axis = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,"))
    return text, axis + 1, lines[axis].count(",") + 1


def vicon_text(m) -> tuple[str, int, int]:
    text = vicon_samples.format_nexus_csv(*vicon_samples.sample_markers(m))
    lines = text.split("\n")
    title = lines.index(next(ln for ln in lines if ln.startswith("Trajectories")))
    return text, title + 5, lines[title + 3].count(",") + 1


def joint_text(m, folder: Path, stem: str) -> tuple[str, int, int]:
    scale = 1.0 / LENGTH_UNITS["mm"]
    text = joint_csv_samples.format_joint_csv(
        m, joint_csv_samples.SAMPLE_NAMES, scale, "z", marker=True, time_column=False
    )
    mapping = {"units": "mm", "up": "z", "fps": m.fps, "joints": joint_csv_samples.SAMPLE_NAMES}
    (folder / f"{stem}.mapping.json").write_text(json.dumps(mapping))
    lines = text.split("\n")
    return text, 2, lines[1].count(",") + 1


def csv_text(fmt: str, m, folder: Path, stem: str) -> tuple[str, int, int]:
    if fmt == "optitrack":
        return motive_text(m)
    if fmt == "vicon":
        return vicon_text(m)
    return joint_text(m, folder, stem)


def with_line(text: str, index: int, line: str, replace: bool = False) -> str:
    lines = text.split("\n")
    lines[index : index + replace] = [line]
    return "\n".join(lines)


FORMATS = ["optitrack", "vicon", "joint_csv"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_good_csv_still_reads(fmt, motion, tmp_path):
    """The checks pass the writers' own files (so a refusal below is the damage, not the format)."""
    text, _, _ = csv_text(fmt, motion, tmp_path, "good")
    p = tmp_path / "good.csv"
    p.write_text(text)
    assert adapter_for(p).name == fmt
    takes = list(adapter_for(p).read(p))
    assert takes and len(takes[0].times) == len(motion.times)


@pytest.mark.parametrize("fmt", FORMATS)
def test_huge_data_row_refused_quickly_in_little_memory(fmt, motion, tmp_path):
    """One 64 MB data row: refused by its length before anything splits it (a 200 MB Motive row
    used to take 3.7 GB and 10 s to be refused by the column count)."""
    text, first, n_cols = csv_text(fmt, motion, tmp_path, "huge")
    row = "1.25," * (HUGE_ROW_BYTES // 5) + "1.25"
    at = first + 3  # the fourth data row, 0-based line index
    p = tmp_path / "huge.csv"
    p.write_text(with_line(text, at, row))
    size = p.stat().st_size
    r = run_child(p)
    assert r["adapter"] == fmt
    assert "error" in r, r
    assert str(p) in r["error"]
    assert (
        f"data line {at + 1} is {len(row)} characters: too long for the {n_cols} columns the header names" in r["error"]
    ), r["error"]
    assert r["seconds"] < 5, r
    # the text read (bytes, then str) is all it holds: 2x the file
    assert r["peak"] < 2.6 * size + 32 * MB, f"peak {r['peak'] / MB:.0f} MB for a {size / MB:.0f} MB file"


@pytest.mark.parametrize("fmt", FORMATS)
def test_too_many_cells_refused_before_parsing(fmt, motion, tmp_path):
    """A row short enough but with more cells than columns: refused by a count of its commas."""
    text, first, n_cols = csv_text(fmt, motion, tmp_path, "cells")
    p = tmp_path / "cells.csv"
    p.write_text(with_line(text, first + 5, ",".join(["1"] * (3 * n_cols)), replace=True))
    with pytest.raises(AdapterError) as e:
        list(adapter_for(p).read(p))
    assert str(p) in str(e.value)
    assert f"data line {first + 6} has {3 * n_cols} cells: more than the {n_cols} columns the header names" in str(
        e.value
    )


@pytest.mark.parametrize("fmt", FORMATS)
def test_huge_header_row_refused_unsplit(fmt, motion, tmp_path):
    """A header row over 1 MiB is refused before the csv module splits it into cells."""
    text, first, _ = csv_text(fmt, motion, tmp_path, "header")
    lines = text.split("\n")
    k = {"optitrack": 3, "vicon": first - 3, "joint_csv": 1}[fmt]  # Name row / marker names / header
    lines[k] += ",x" * ct.MAX_HEADER_LINE_CHARS
    p = tmp_path / "header.csv"
    p.write_text("\n".join(lines))
    with pytest.raises(AdapterError) as e:
        list(adapter_for(p).read(p))
    assert str(p) in str(e.value)
    assert f"header line {k + 1} is over {ct.MAX_HEADER_LINE_CHARS} characters" in str(e.value)


def test_line_check_finds_the_long_line_by_window():
    """check_data_lines itself: lines at the limit pass, one character more is refused, by line."""
    ok = "\n".join(["1,2"] * 5 + ["a" * (2 * ct.MAX_CELL_CHARS + 1)] + ["1,2"] * 5)
    ct.check_data_lines("f.csv", ok, 0, len(ok), 2, 10)
    bad = ok.replace("a" * (2 * ct.MAX_CELL_CHARS + 1), "a" * (2 * ct.MAX_CELL_CHARS + 2))
    with pytest.raises(AdapterError, match=r"f.csv: data line 15 is 130 characters: too long for the 2 columns"):
        ct.check_data_lines("f.csv", bad, 0, len(bad), 2, 10)


# ------------------------------------------------------------------------ valid long inputs
def long_bvh(m, path: Path, target: int) -> Path:
    """A valid BVH of about `target` bytes: the sample motion's frames repeated."""
    text = bvh_format.format_bvh(bvh_samples.rig_bvh(m.rotations, m.root_position, m.fps, "cmu"))
    head, _, rest = text.partition("MOTION\n")
    frames = rest.split("\n", 2)[2]
    reps = max(1, target // len(frames))
    n = len(m.rotations) * reps
    with open(path, "w") as f:
        f.write(f"{head}MOTION\nFrames: {n}\nFrame Time: {1.0 / m.fps:.7f}\n")
        for _ in range(reps):
            f.write(frames)
    return path


def test_long_bvh_within_a_few_times_its_size(motion, tmp_path):
    """Parse, forward kinematics and resampling work a chunk at a time: a 24 MB BVH's per-input
    path peaks near 4x its size (it was 14x: the text copied three times, the frames' transforms
    of every node, every body point low-passed at once)."""
    p = long_bvh(motion, tmp_path / "long.bvh", 24 * MB)
    size = p.stat().st_size
    r = run_child(p)
    assert r.get("rows", 0) > 1, r
    assert r["peak"] < 5 * size + 48 * MB, f"peak {r['peak'] / MB:.0f} MB for a {size / MB:.0f} MB BVH"


def test_long_motive_csv_within_a_few_times_its_size(motion, tmp_path):
    """numeric_block fills and parses a chunk of lines at a time: a 24 MB Motive CSV peaks near 2x
    (it was 9x: five filled copies of the text, and StringIO's 4 bytes a character)."""
    text, first, _ = motive_text(motion)
    lines = text.rstrip("\n").split("\n")
    block = "\n".join(lines[first:]) + "\n"
    p = tmp_path / "long.csv"
    with open(p, "w") as f:
        f.write("\n".join(lines[:first]) + "\n")
        for _ in range(24 * MB // len(block)):
            f.write(block)
    size = p.stat().st_size
    r = run_child(p)
    assert r.get("rows", 0) > 1, r
    assert r["peak"] < 3 * size + 48 * MB, f"peak {r['peak'] / MB:.0f} MB for a {size / MB:.0f} MB Motive CSV"


# ----------------------------------------------------------------------------------- shards
@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    from animgan.pipeline.build import build

    src = tmp_path_factory.mktemp("memsrc")
    for m in rc.small_motions(2.0)[:10]:
        bvh_samples.write_sample(m, src)
    out = tmp_path_factory.mktemp("memout") / "ds"
    build([src], out, workers=0, shard_rows=3, progress=False)
    # shards hold one split each: shard 0 is the train split's first, full with 10 takes
    assert mf.load(out)["shards"][0]["rows"] == 3
    return out


@pytest.fixture
def ds(built, tmp_path, monkeypatch) -> Path:
    """A copy of the set; decoding a shard (pq.read_table) fails the test, so a refusal must
    come from the footer."""
    import shutil

    out = tmp_path / "ds"
    shutil.copytree(built, out)
    monkeypatch.setattr(mf.pq, "read_table", _no_decoding)
    return out


def _no_decoding(*_a, **_k):
    raise AssertionError("the shard was decoded before it was checked")


def _tamper(ds: Path, table: pa.Table, **write) -> Path:
    """Write `table` over shard 0 and fix the manifest's hash, rows and bytes up to match."""
    m = json.loads((mf.snapshot(ds) / mf.MANIFEST).read_text())
    p = mf.snapshot(ds) / m["shards"][0]["path"]
    pq.write_table(table, p, compression="zstd", **write)
    m["shards"][0].update(sha256=sha256_file(p), rows=table.num_rows, bytes=p.stat().st_size)
    (mf.snapshot(ds) / mf.MANIFEST).write_text(json.dumps(m))
    return p


def _bomb(table: pa.Table, frames: int) -> pa.Table:
    """`table` with row 0's rotations replaced by `frames` frames of zeros (same schema)."""
    from animgan.pipeline.rows import frames_column
    from animgan.schemas.shards import frames_array

    col = table.column("rotations").combine_chunks()
    items = [np.zeros((frames, 84), np.float32)] + [frames_array(col, r, 84) for r in range(1, table.num_rows)]
    k = table.schema.get_field_index("rotations")
    return table.set_column(k, table.schema.field(k), frames_column(items, 84))


@pytest.mark.parametrize("dictionary", [True, False])
def test_decompression_bomb_refused_before_decoding(ds, dictionary):
    """100,000 frames of zeros in one row (34 MB decoded, a few KB on disk): over the bound of 3
    rows of at most 300 frames.  Dictionary pages declare only the indices' size uncompressed,
    so the value count is checked too."""
    p0 = mf.snapshot(ds) / json.loads((mf.snapshot(ds) / mf.MANIFEST).read_text())["shards"][0]["path"]
    table = pq.ParquetFile(p0).read()
    p = _tamper(ds, _bomb(table, 100_000), use_dictionary=dictionary)
    assert p.stat().st_size < 2 * MB
    with pytest.raises(mf.ManifestError) as e:
        mf.read_table(ds)
    msg = str(e.value)
    assert str(p) in msg and "over the bound of" in msg and "for 3 rows (wrong or tampered shard)" in msg, msg
    size = int(re.search(r"decodes to (\d+) bytes", msg).group(1))
    assert size >= 100_000 * 84 * 4


def test_footer_row_count_checked_before_decoding(ds):
    m = json.loads((mf.snapshot(ds) / mf.MANIFEST).read_text())
    m["shards"][0]["rows"] += 1
    (mf.snapshot(ds) / mf.MANIFEST).write_text(json.dumps(m))
    with pytest.raises(mf.ManifestError, match="3 rows, manifest says 4"):
        mf.read_table(ds)


def test_footer_schema_checked_before_decoding(ds):
    p0 = mf.snapshot(ds) / json.loads((mf.snapshot(ds) / mf.MANIFEST).read_text())["shards"][0]["path"]
    t = pq.ParquetFile(p0).read()
    _tamper(ds, t.drop_columns(["meta_json"]))
    with pytest.raises(mf.ManifestError, match="columns or types differ"):
        mf.read_table(ds)


def test_intact_set_within_its_bounds(built):
    """The checks pass a real build (and decode it: read_table is not patched here)."""
    t = mf.read_table(built)
    assert t.num_rows == sum(s["rows"] for s in mf.load(built)["shards"])
