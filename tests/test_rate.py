"""The data set's rate and clip length are build settings (`--fps`, `--max-frames`): recorded in
the manifest and the schema metadata, and read back by the validator, the trainer, generation and
evaluation (`evaluate --references` included); the feature statistics beside them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from animgan.cli import main
from animgan.ops import resample
from animgan.schemas import manifest as mf
from animgan.schemas import shards

torch = pytest.importorskip("torch")

from train_settings import TINY  # noqa: E402

from animgan.formats import bvh as bvh_format  # noqa: E402
from animgan.model import evaluate as ev  # noqa: E402
from animgan.model.checkpoint import load_checkpoint  # noqa: E402
from animgan.model.generate import generate  # noqa: E402
from animgan.model.train import train  # noqa: E402

STAGES = ["--stages", "embedding,augment,negatives", "--embedding-epochs", "3", "-q"]


def _build(inputs, out, *extra) -> None:
    assert main(["build", *map(str, inputs), "-o", str(out), *extra]) == 0


@pytest.fixture(scope="module")
def builds(sample_corpus, tmp_path_factory):
    """The sample corpus's BVH takes at the default rate and at 20 fps (clips of at most 120 frames)."""
    root = tmp_path_factory.mktemp("rate")
    _build([sample_corpus / "bvh"], root / "at5", *STAGES)
    _build([sample_corpus / "bvh"], root / "at20", "--fps", "20", "--max-frames", "120", *STAGES)
    return root / "at5", root / "at20"


def test_the_rate_is_recorded_everywhere_and_validates(builds, capsys):
    _, at20 = builds
    at20 = mf.snapshot(at20)
    m = mf.load(at20)
    assert mf.rate(m) == (20.0, 120) and m["skeleton"]["fps"] == 20.0
    for sub in ("", "augmented", "negatives"):
        folder = at20 / sub
        for s in mf.load(folder)["shards"]:
            assert shards.schema_fps(pq.read_schema(folder / s["path"])) == 20.0, (sub, s["path"])
    t = mf.read_table(at20, columns=["fps", "n_frames"])
    assert set(t.column("fps").to_pylist()) == {20.0} and max(t.column("n_frames").to_pylist()) <= 120
    assert main(["validate", str(at20), "--fk"]) == 0
    capsys.readouterr()
    assert main(["info", str(at20), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["fps"] == 20.0


def test_the_same_takes_last_as_long_at_either_rate(builds):
    """Resampling follows the rate: each take's clips cover the same seconds at 5 and 20 fps."""

    def seconds(out):
        d = mf.read_table(out, columns=["source_sha256", "n_frames", "fps"]).to_pydict()
        total: dict[str, float] = {}
        for sha, n, fps in zip(d["source_sha256"], d["n_frames"], d["fps"]):
            total[sha] = total.get(sha, 0.0) + (n - 1) / fps
        return total

    a, b = seconds(builds[0]), seconds(builds[1])
    assert set(a) == set(b)
    # a clip boundary at 20 fps can drop up to one 5 fps frame interval per piece
    assert all(abs(a[k] - b[k]) <= 0.2 * 3 for k in a), {k: (a[k], b[k]) for k in a}
    assert sum(b.values()) > 0


def test_the_anti_alias_cutoff_follows_the_rate():
    """A 6 Hz motion survives a 20 fps build (cutoff 8 Hz) and is filtered out at 5 fps (2 Hz)."""
    t = np.arange(0, 4, 1 / 120)
    x = np.sin(2 * np.pi * 6 * t)[:, None]
    _, at20 = resample.resample(x, t, 120.0, 20.0)
    _, at5 = resample.resample(x, t, 120.0, 5.0)
    assert np.abs(at20[20:-20]).max() > 0.5 and np.abs(at5[5:-5]).max() < 0.05


def test_a_bad_rate_or_length_is_a_usage_error(sample_corpus, tmp_path):
    assert main(["build", str(sample_corpus / "bvh"), "-o", str(tmp_path / "o"), "--fps", "0"]) == 2
    assert main(["build", str(sample_corpus / "bvh"), "-o", str(tmp_path / "o"), "--max-frames", "1"]) == 2


def test_feature_statistics_are_those_of_the_train_split(builds):
    at5 = builds[0]
    stats = mf.load(at5)["statistics"]
    t = mf.read_table(at5)
    train = t.filter(np.asarray([s == "train" for s in t.column("split").to_pylist()]))
    rot = np.concatenate([np.asarray(r, np.float64) for r in train.column("rotations").to_pylist()])
    jp = np.concatenate([np.asarray(r, np.float64) for r in train.column("joint_positions").to_pylist()])
    vel = np.concatenate(
        [np.diff(np.asarray(r, np.float64), axis=0) * 5.0 for r in train.column("root_position").to_pylist()]
    )
    assert stats["clips"] == train.num_rows
    for name, ref in (("rotations", rot), ("joint_positions", jp), ("root_velocity", vel)):
        assert stats[name]["values"] == len(ref)
        np.testing.assert_allclose(stats[name]["mean"], ref.mean(0), atol=2e-6)
        np.testing.assert_allclose(stats[name]["std"], ref.std(0), atol=2e-5)


def test_a_20_fps_build_trains_and_generates_at_20_fps(builds, tmp_path):
    _, at20 = builds
    run = tmp_path / "cgan20"
    train(at20, run, "cgan", epochs=1, seed=0, **TINY)
    assert load_checkpoint(run / "last.pt")["fps"] == 20.0
    s = generate(run, None, 1, tmp_path / "gen", label="walk", frames=10, preview=False)
    parsed = bvh_format.parse(open(s["files"][0]).read())
    assert parsed.frame_time == pytest.approx(0.05) and parsed.n_frames == 10 and s["fps"] == 20.0
    stc = tmp_path / "stc20"
    train(at20, stc, "stc", epochs=1, seed=0, **TINY)
    with pytest.raises(ValueError, match="trained at 20 fps"):  # a 20 fps run scored on 5 fps data
        ev.evaluate(stc, None, builds[0], tmp_path / "ev", n_refs=2, repeats=1, recogniser_epochs=1, figures=False)


def test_evaluate_against_references_from_another_build(builds, sample_corpus, tmp_path):
    """`--references OTHER`: references come from the other build only, minus its clips of inputs
    the training build also holds (by content), minus labels the runs never saw (counted)."""
    at5 = builds[0]
    stc, cgan = tmp_path / "stc", tmp_path / "cgan"
    train(at5, stc, "stc", epochs=1, seed=0, **TINY)
    train(at5, cgan, "cgan", epochs=1, seed=0, **TINY)
    other_in = tmp_path / "other_inputs"
    shutil.copytree(sample_corpus / "mmm", other_in / "mmm")
    shutil.copytree(sample_corpus / "ntu", other_in / "ntu")  # NTU action names: not the runs' labels
    seen = sorted((sample_corpus / "bvh").glob("walk_*.bvh"))[0]
    shutil.copyfile(seen, other_in / seen.name)  # an input the runs were trained on
    shutil.copyfile(seen.with_suffix(".labels.json"), other_in / seen.with_suffix(".labels.json").name)
    # a training take in other bytes (CRLF line ends): the same clips, a near-duplicate, not a reference
    t = mf.read_table(at5, columns=["source_path", "split"]).to_pydict()
    trained = next(p for p, s in zip(t["source_path"], t["split"]) if s == "train" and p.endswith(".bvh"))
    src = sample_corpus / "bvh" / Path(trained).name
    (other_in / f"resaved_{src.name}").write_bytes(src.read_bytes().replace(b"\n", b"\r\n"))
    label_file = src.with_name(src.name.split(".")[0] + ".labels.json")
    if label_file.is_file():
        shutil.copyfile(label_file, other_in / f"resaved_{label_file.name}")
    other = tmp_path / "other"
    _build([other_in], other, "--stages", "none", "-q", "--keep-duplicates")
    other_ids = set(mf.read_table(other, columns=["seq_id"]).column("seq_id").to_pylist())
    res = ev.evaluate(
        stc, cgan, at5, tmp_path / "ev", n_refs=6, repeats=1, recogniser_epochs=2, figures=False, references=other
    )
    assert res["references"] and set(res["references"]) <= other_ids
    left = res["references_from"]["left_out"]
    assert left["in_training_build"] >= 1 and left["label_unknown_to_the_runs"] >= 1
    assert left["near_duplicate_of_training"] >= 1, left
    assert res["summary"]["embedded"]["d_reference"]["mean"] > 0  # the reference through the embedding alone
    assert res["references_from"]["build"] == str(other)
    assert "separate build" in (tmp_path / "ev" / "report.md").read_text()
    vocab = set(res["recogniser"]["vocab"])
    labels = dict(zip(*mf.read_table(other, columns=["seq_id", "label"]).to_pydict().values()))
    assert {labels[i] for i in res["references"]} <= vocab
