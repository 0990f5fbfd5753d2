"""The shard contract guards itself: every violation is reported with its reason."""

import json

import numpy as np
import pyarrow as pa
import pytest

from animgan.core.motion import Provenance, Take
from animgan.ops import clips as clipops
from animgan.pipeline.rows import clips_to_table
from animgan.pipeline.sample_corpus import motions
from animgan.schemas import shards


@pytest.fixture(scope="module")
def table():
    out = []
    for m in motions(seed=0)[:3]:
        take = Take(
            m.points(), m.times, m.fps, Provenance("test", "unit", m.name, m.name.ljust(64, "0"), label=m.label)
        )
        out += clipops.take_to_clips(take)
    return clips_to_table(out)


def test_valid_table_passes(table):
    assert shards.validate_table(table) == []
    assert shards.check_positions(table) == []
    assert table.schema.metadata[b"animgan_schema_version"] == shards.SCHEMA_VERSION.encode()


def _replace(table, name, values):
    i = table.schema.get_field_index(name)
    return table.set_column(i, table.schema.field(name), pa.array(values, type=table.schema.field(name).type))


def _rot_with(table, row, fn):
    col = table.column("rotations").to_pylist()
    arr = np.array(col[row], dtype=np.float32)
    col[row] = fn(arr).tolist()
    return _replace(table, "rotations", col)


@pytest.mark.parametrize(
    "mutate,reason",
    [
        (lambda t: _replace(t, "fps", [30.0] * t.num_rows), "fps"),
        (lambda t: _replace(t, "split", ["holdout"] + t.column("split").to_pylist()[1:]), "split"),
        (lambda t: _replace(t, "kind", ["fake"] + t.column("kind").to_pylist()[1:]), "kind"),
        (lambda t: _replace(t, "kind", ["augmented"] + t.column("kind").to_pylist()[1:]), "no derived_from"),
        (
            lambda t: _replace(t, "derived_from", [["x"]] + t.column("derived_from").to_pylist()[1:]),
            "real clip is derived_from",
        ),
        (
            lambda t: _replace(t, "seq_id", [t.column("seq_id")[1].as_py()] + t.column("seq_id").to_pylist()[1:]),
            "duplicate",
        ),
        (
            lambda t: _replace(
                t, "n_frames", [t.column("n_frames")[0].as_py() + 1] + t.column("n_frames").to_pylist()[1:]
            ),
            "frames",
        ),
        (lambda t: _replace(t, "n_frames", [301] + t.column("n_frames").to_pylist()[1:]), "n_frames"),
        (lambda t: _rot_with(t, 0, lambda a: a * 1.1), "norm"),
        (lambda t: _rot_with(t, 0, lambda a: np.concatenate([a[:1], -a[1:2], a[2:]])), "sign flip"),
        (
            lambda t: _rot_with(t, 0, lambda a: np.where(np.arange(a.size).reshape(a.shape) == 5, np.nan, a)),
            "non-finite",
        ),
        (lambda t: _replace(t, "meta_json", ["[1]"] + t.column("meta_json").to_pylist()[1:]), "meta_json"),
        (lambda t: t.drop_columns(["label"]), "missing columns"),
        (
            lambda t: t.set_column(
                t.schema.get_field_index("n_frames"), "n_frames", t.column("n_frames").cast(pa.int64())
            ),
            "type",
        ),
    ],
)
def test_each_violation_is_caught(table, mutate, reason):
    problems = shards.validate_table(mutate(table))
    assert problems, reason
    assert any(reason in str(p) for p in problems), [str(p) for p in problems]


def test_the_old_lineage_column_is_refused_by_name(table):
    """Schema 2.0 renamed `parents` (read as the skeleton's parent joints) to `derived_from`."""
    old = table.rename_columns(["parents" if n == "derived_from" else n for n in table.column_names])
    problems = shards.validate_table(old)
    assert problems and "'parents' is 'derived_from' since shard schema 2.0" in str(problems[0])


def test_the_rate_is_the_data_sets(table):
    """Every row's fps must be the rate the data set records (schema metadata or the caller's)."""
    assert shards.schema_fps(table.schema) == shards.DEFAULT_FPS
    assert any("fps 5 is not the data set's 20" in str(p) for p in shards.validate_table(table, fps=20.0))
    at20 = _replace(table, "fps", [20.0] * table.num_rows).replace_schema_metadata(shards.schema_for(20.0).metadata)
    assert shards.schema_fps(at20.schema) == 20.0 and shards.validate_table(at20) == []
    long = _replace(table, "n_frames", [301] + table.column("n_frames").to_pylist()[1:])
    assert any("outside 1..300" in str(p) for p in shards.validate_table(long))
    assert all("outside" not in str(p) for p in shards.validate_table(long, max_frames=400))


def test_positions_must_match_fk(table):
    col = table.column("joint_positions").to_pylist()
    col[0] = (np.array(col[0]) + 0.1).tolist()
    bad = _replace(table, "joint_positions", col)
    assert shards.check_positions(bad)


def test_schema_documents_every_column():
    for f in shards.SCHEMA:
        assert f.metadata and f.metadata[b"doc"]
    assert json.loads(shards.SCHEMA.metadata[b"skeleton"])[0] == "Hips"


def test_fk_from_the_shard_metadata_alone(corpus, tmp_path):
    """A reader with pyarrow and numpy only: the skeleton in the schema metadata reproduces the
    joint_positions column (quaternions w, x, y, z; offsets in metres; parents before children)."""
    import pyarrow.parquet as pq

    from animgan.pipeline import rows

    path = tmp_path / "clips.parquet"
    pq.write_table(rows.clips_to_table(corpus[:5]), path)
    meta = json.loads(pq.read_schema(path).metadata[b"animgan_skeleton"])
    parents, offsets = meta["parents"], np.asarray(meta["offsets_m"])
    table = pq.read_table(path)
    for r in range(table.num_rows):
        q = np.asarray(table.column("rotations")[r].as_py(), np.float64).reshape(-1, len(parents), 4)
        root = np.asarray(table.column("root_position")[r].as_py(), np.float64)
        w, x, y, z = np.moveaxis(q, -1, 0)
        rot = np.stack(
            [
                np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
            ],
            -2,
        )
        g, p = np.zeros_like(rot), np.zeros(q.shape[:2] + (3,))
        for j, pa_ in enumerate(parents):
            g[:, j] = rot[:, j] if pa_ < 0 else g[:, pa_] @ rot[:, j]
            p[:, j] = root if pa_ < 0 else p[:, pa_] + g[:, pa_] @ offsets[j]
        want = np.asarray(table.column("joint_positions")[r].as_py()).reshape(p.shape)
        np.testing.assert_allclose(p, want, atol=2e-5)
    assert meta["units"] == "metres" and meta["fps"] == 5.0 and meta["joints"][0] == "Hips"
