"""HumanML3D joints (`new_joints/<id>.npy`) with captions and the official split lists: the real
sample, fixtures written by the project's own writer, and bad files."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from animgan.adapters import humanml3d as h
from animgan.adapters.base import AdapterError, adapter_for
from animgan.core import skeleton as sk
from animgan.pipeline.build import build
from animgan.pipeline.sample_corpus import motions
from animgan.pipeline.samples import humanml3d as h_samples
from animgan.schemas import manifest as mf
from animgan.schemas.shards import check_positions, validate_table

# canonical bone (joint -> child) <- SMPL bone, for direction checks
BONES = {
    ("LeftArm", "LeftForeArm"): ("left_shoulder", "left_elbow"),
    ("LeftForeArm", "LeftHand"): ("left_elbow", "left_wrist"),
    ("RightArm", "RightForeArm"): ("right_shoulder", "right_elbow"),
    ("RightForeArm", "RightHand"): ("right_elbow", "right_wrist"),
    ("LeftUpLeg", "LeftLeg"): ("left_hip", "left_knee"),
    ("LeftLeg", "LeftFoot"): ("left_knee", "left_ankle"),
    ("RightUpLeg", "RightLeg"): ("right_hip", "right_knee"),
    ("RightLeg", "RightFoot"): ("right_knee", "right_ankle"),
    ("Hips", "Neck"): ("pelvis", "neck"),
}


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def bone_errors(canonical: np.ndarray, smpl: np.ndarray) -> np.ndarray:
    """Per bone and frame, degrees between the clip's bone directions and the source's, after the
    one turn about Y that aligns them best (a clip is normalised to face +Z)."""
    best = None
    for yaw in np.radians(np.arange(0.0, 360.0, 0.5)):
        c, s = np.cos(yaw), np.sin(yaw)
        turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        err = np.stack(
            [
                np.degrees(
                    np.arccos(
                        np.clip(
                            np.sum(
                                _unit(canonical[:, sk.INDEX[b]] - canonical[:, sk.INDEX[a]])
                                * (_unit(smpl[:, h.J[e]] - smpl[:, h.J[d]]) @ turn.T),
                                -1,
                            ),
                            -1,
                            1,
                        )
                    )
                )
                for (a, b), (d, e) in BONES.items()
            ]
        )
        if best is None or np.median(err) < np.median(best):
            best = err
    return best


def _at(times_src, xyz, times):
    flat = xyz.reshape(len(xyz), -1)
    return np.stack([np.interp(times, times_src, flat[:, k]) for k in range(flat.shape[1])], 1).reshape(
        len(times), *xyz.shape[1:]
    )


def _only_clip(out):
    t = mf.read_table(out)
    assert validate_table(t) == [] and check_positions(t) == []
    return t


def test_the_real_sample_keeps_its_bone_directions(shared_data, tmp_path):
    src = shared_data / "humanml3d" / "012314.npy"
    folder = tmp_path / "HumanML3D" / "new_joints"
    folder.mkdir(parents=True)
    shutil.copyfile(src, folder / src.name)
    m = build([tmp_path / "HumanML3D"], tmp_path / "out", progress=False, workers=0)
    assert m["totals"]["ok"] == 1 and m["totals"]["failed"] == 0
    t = _only_clip(tmp_path / "out")
    row = t.slice(0, 1).to_pylist()[0]
    assert row["source"] == "humanml3d" and row["source_fps"] == 20.0 and row["dataset"] == "humanml3d"
    jp = np.asarray(row["joint_positions"]).reshape(-1, 21, 3)
    xyz = np.load(src)
    err = bone_errors(jp, _at(np.arange(len(xyz)) / 20.0, xyz, row["start_time"] + np.arange(len(jp)) / 5.0))
    assert np.median(err) < 3.0 and np.percentile(err, 90) < 8.0, np.median(err, axis=1)
    # upright, on the floor: the feet's lowest points sit at y = 0 within the documented 2 cm
    feet = jp[:, list(sk.FOOT_JOINTS), 1]
    assert abs(np.median(feet.min(1))) < 0.03 and feet.min() > -0.021
    assert np.median(jp[:, sk.INDEX["Head"], 1] - jp[:, sk.INDEX["Hips"], 1]) > 0.4  # upright


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """Sample motions written in HumanML3D's layout by the project's own writer."""
    root = tmp_path_factory.mktemp("hml") / "HumanML3D"
    chosen = [m for m in motions() if m.name.endswith(h_samples.SAMPLE_TAKE)][:3]
    for m in chosen:
        h_samples.write_sample(m, root)
    return root, chosen


def test_round_trip_recovers_the_written_motion(written, tmp_path):
    root, chosen = written
    build([root], tmp_path / "out", progress=False, workers=0)
    t = _only_clip(tmp_path / "out").to_pylist()
    by_take = {json.loads(r["meta_json"])["take_id"]: r for r in t if r["clip_index"] == 0}
    for m in chosen:
        r = by_take[m.name]
        assert (r["label"], r["style"], r["subject"]) == (m.label, m.style, m.subject)
        assert r["text"][0] == f"a person does a {m.style} {m.label}"
        jp = np.asarray(r["joint_positions"]).reshape(-1, 21, 3)
        truth = h_samples.sample_joints(m)
        err = bone_errors(jp, _at(np.arange(len(truth)) / 20.0, truth, r["start_time"] + np.arange(len(jp)) / 5.0))
        assert np.median(err) < 3.0, (m.name, np.median(err, axis=1))


def test_captions_and_official_splits(written, tmp_path):
    """HumanML3D's numeric ids, its mirrored copies `M<id>` and its split lists."""
    root = tmp_path / "HumanML3D"
    (root / "new_joints").mkdir(parents=True)
    (root / "texts").mkdir()
    src = sorted((written[0] / "new_joints").glob("*.npy"))
    a, b, c = "000001", "000002", "000003"
    for name, f in zip((a, b, c), src):
        shutil.copyfile(f, root / "new_joints" / f"{name}.npy")
    # a mirrored copy listed in train while its original is in test: one take, so both are test
    np.save(root / "new_joints" / f"M{a}.npy", np.load(src[0]) * np.array([-1.0, 1.0, 1.0], np.float32))
    (root / "test.txt").write_text(f"{a}\n")
    (root / "train.txt").write_text(f"M{a}\n{b}\n")
    (root / "val.txt").write_text(f"{c}\n")
    (root / "texts" / f"{b}.txt").write_text(
        "a person waves#a/DET#0.0#0.0\nthen bows low#then/ADV#2.5#4.0\nbroken line#tok#x#y\n"
    )
    m = build([root], tmp_path / "out", progress=False, workers=0)
    assert m["split"]["official_groups"] == 3 and m["totals"]["companion_files"] == 4
    rows = mf.read_table(tmp_path / "out").to_pylist()
    split = {json.loads(r["meta_json"])["humanml3d_id"]: r["split"] for r in rows}
    assert split[a] == split[f"M{a}"] == "test" and split[b] == "train" and split[c] == "val", split
    rb = next(r for r in rows if json.loads(r["meta_json"])["humanml3d_id"] == b)
    assert rb["text"] == ["a person waves", "then bows low", "broken line"] and rb["label"] is None
    assert json.loads(rb["meta_json"])["captions"][1] == {"text": "then bows low", "start": 2.5, "end": 4.0}
    report = json.loads((mf.snapshot(tmp_path / "out") / mf.REPORT).read_text())
    assert any("start/end are not numbers" in w for w in sum(report["warnings"].values(), []))
    # an edited caption file (a companion) relabels the take on the next build
    (root / "texts" / f"{b}.txt").write_text("a person jumps#a/DET#0.0#0.0\n")
    build([root], tmp_path / "out", progress=False, workers=0)
    rows = mf.read_table(tmp_path / "out").to_pylist()
    assert next(r for r in rows if json.loads(r["meta_json"])["humanml3d_id"] == b)["text"] == ["a person jumps"]
    # without the lists (--split-by official still), the ids are hashed by take: M<id> beside <id>
    for f in ("test.txt", "train.txt", "val.txt"):
        (root / f).unlink()
    build([root], tmp_path / "out2", progress=False, workers=0)
    split = {
        json.loads(r["meta_json"])["humanml3d_id"]: r["split"] for r in mf.read_table(tmp_path / "out2").to_pylist()
    }
    assert split[a] == split[f"M{a}"]


def test_bad_files_are_refused_by_name(tmp_path):
    ok = np.zeros((10, 22, 3), np.float32)
    np.save(tmp_path / "objects.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    np.save(tmp_path / "wide.npy", np.zeros((10, 263), np.float32))  # HumanML3D's feature vectors
    np.save(tmp_path / "good.npy", ok)
    (tmp_path / "cut.npy").write_bytes((tmp_path / "good.npy").read_bytes()[:200])
    (tmp_path / "nan.npy").write_bytes(b"")
    np.save(tmp_path / "nan.npy", np.full((10, 22, 3), np.nan, np.float32))
    assert adapter_for(tmp_path / "objects.npy") is None and adapter_for(tmp_path / "wide.npy") is None
    assert adapter_for(tmp_path / "good.npy") is h.ADAPTER
    with pytest.raises(AdapterError, match="pickle"):
        list(h.read_takes(tmp_path / "objects.npy"))
    for name, why in (("cut.npy", "unreadable array"), ("nan.npy", "no frame has finite")):
        with pytest.raises(AdapterError, match=why) as e:
            list(h.read_takes(tmp_path / name))
        assert name in str(e.value)
    m = build([tmp_path], tmp_path.with_name(tmp_path.name + "_out"), progress=False, workers=0)
    failed = {i["path"].rsplit("/", 1)[-1]: i["error"] for i in m["inputs"] if i["status"] == "failed"}
    assert {"cut.npy", "nan.npy"} <= set(failed)


def test_an_option_the_format_does_not_take_is_reported(written, tmp_path, capsys):
    """--unit on HumanML3D files (metres by definition) had no effect: the build says so."""
    from animgan.adapters.base import honoured_options
    from animgan.cli import main

    assert "unit" not in honoured_options(h.ADAPTER)
    assert main(["build", str(written[0]), "-o", str(tmp_path / "out"), "--unit", "cm", "--stages", "none", "-q"]) == 0
    assert json.loads((mf.snapshot(tmp_path / "out") / mf.REPORT).read_text())["options_not_used"] == {
        "unit": ["humanml3d"]
    }
    assert "--unit does not apply to the humanml3d input(s)" in capsys.readouterr().out
