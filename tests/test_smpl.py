"""SMPL-family parameters: AMASS takes (the real samples, checked against their own mocap
markers), an AMASS folder tree with its shape.npz companions, video-mocap SMPL parameters, a
user's body model, and bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from animgan.adapters import smpl, smpl_body
from animgan.adapters.base import AdapterError, adapter_for
from animgan.core import skeleton as sk
from animgan.pipeline.build import build
from animgan.pipeline.samples import smpl as smpl_samples
from animgan.schemas import manifest as mf
from animgan.schemas.shards import check_positions, validate_table

# bone (canonical joint -> child) <- (marker(s) at its start, marker(s) at its end): joint
# centres as the mean of a lateral and a medial marker where the marker set has both
MARKER_BONES = {
    "amass_sample.npz": {
        ("LeftArm", "LeftForeArm"): (("LFSH", "LBSH"), ("LELB", "LIEL")),
        ("LeftForeArm", "LeftHand"): (("LELB", "LIEL"), ("LOWR", "LIWR")),
        ("RightArm", "RightForeArm"): (("RFSH", "RBSH"), ("RELB", "RIEL")),
        ("RightForeArm", "RightHand"): (("RELB", "RIEL"), ("ROWR", "RIWR")),
        ("LeftLeg", "LeftFoot"): (("LKNE", "LKNI"), ("LANK",)),
        ("RightLeg", "RightFoot"): (("RKNE", "RKNI"), ("RANK",)),
    },
    # this marker set has no medial right wrist marker: that forearm is left out
    "dmpl_sample.npz": {
        ("LeftArm", "LeftForeArm"): (("LSHO",), ("LELB", "LELBIN")),
        ("LeftForeArm", "LeftHand"): (("LELB", "LELBIN"), ("LOWR", "LIWR")),
        ("RightArm", "RightForeArm"): (("RSHO",), ("RELB", "RELBIN")),
        ("LeftLeg", "LeftFoot"): (("LKNE", "LKNI"), ("LANK",)),
        ("RightLeg", "RightFoot"): (("RKNE", "RKNI"), ("RANK",)),
    },
}


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(_unit(a) * _unit(b), -1), -1, 1)))


def marker_directions(path: Path, times: np.ndarray | None = None) -> dict[tuple[str, str], np.ndarray]:
    """Bone directions (Y up) from the file's own mocap markers, at `times` (s) if given."""
    d = np.load(path, allow_pickle=False)
    labels = [x.decode() for x in d["marker_labels"]]
    mk = d["marker_data"] @ smpl.Z_UP_TO_Y_UP.T
    fps = float(d["mocap_framerate"])
    out = {}
    for bone, (a, b) in MARKER_BONES[path.name].items():
        v = mk[:, [labels.index(n) for n in b]].mean(1) - mk[:, [labels.index(n) for n in a]].mean(1)
        if times is not None:
            src = np.arange(len(v)) / fps
            v = np.stack([np.interp(times, src, v[:, k]) for k in range(3)], 1)
        out[bone] = v
    return out


@pytest.mark.parametrize("name", sorted(MARKER_BONES))
def test_limbs_are_where_the_mocap_markers_are(shared_data, name):
    """The adapter's joints (mean-shape template, before retargeting) point along the limbs
    the file's own markers trace: median under 12 degrees per bone over the take."""
    path = shared_data / "amass" / name
    take = next(smpl.read_takes(path))
    assert take.source_fps == pytest.approx(120.0, abs=1e-3) and take.provenance.meta["smpl_layout"] == "smplh"
    for (a, b), v in marker_directions(path).items():
        err = _angle(take.points[b] - take.points[a], v)  # NaN where a marker was occluded
        assert np.isfinite(err).sum() >= 60 and np.nanmedian(err) < 12.0, (name, a, b, np.nanmedian(err))


def _yaw_aligned(errors_for) -> dict:
    """Per-bone errors at the one turn about Y that minimises the overall median."""
    best = None
    for yaw in np.radians(np.arange(0.0, 360.0, 0.5)):
        c, s = np.cos(yaw), np.sin(yaw)
        e = errors_for(np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]))
        if best is None or np.nanmedian(np.concatenate(list(e.values()))) < np.nanmedian(
            np.concatenate(list(best.values()))
        ):
            best = e
    return best


@pytest.fixture(scope="module")
def amass_build(shared_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("amass") / "out"
    m = build([shared_data / "amass"], out, progress=False, workers=0)
    return out, m


def test_amass_build_validates_upright_on_the_floor_and_on_the_markers(amass_build, shared_data):
    out, m = amass_build
    assert m["totals"]["ok"] == 2 and m["totals"]["failed"] == 0
    t = mf.read_table(out)
    assert validate_table(t) == [] and check_positions(t) == []
    for r in t.to_pylist():
        meta = json.loads(r["meta_json"])
        assert r["source"] == "smpl" and meta["body_shape"].startswith("mean shape")
        jp = np.asarray(r["joint_positions"]).reshape(-1, 21, 3)
        feet = jp[:, list(sk.FOOT_JOINTS), 1]
        assert abs(np.median(feet.min(1))) < 0.03 and feet.min() > -0.021  # on the floor
        assert np.median(jp[:, sk.INDEX["Head"], 1] - jp[:, sk.INDEX["Hips"], 1]) > 0.4  # upright
        path = shared_data / "amass" / Path(r["source_path"]).name
        if path.name != "amass_sample.npz":  # the other take's markers cover too few of its 10 clip frames
            continue
        markers = marker_directions(path, r["start_time"] + np.arange(len(jp)) / r["fps"])
        err = _yaw_aligned(
            lambda turn: {
                bone: _angle(jp[:, sk.INDEX[bone[1]]] - jp[:, sk.INDEX[bone[0]]], v @ turn.T)
                for bone, v in markers.items()
            }
        )
        assert all(np.nanmedian(e) < 12.0 for e in err.values()), {k: np.nanmedian(e) for k, e in err.items()}


def test_an_amass_folder_tree_with_shape_files(shared_data, tmp_path):
    """`<sub-dataset>/<subject>/<take>_poses.npz` + shape.npz: labels from the layout, the shape
    files counted as companions (never listed as unreadable), one subject one split."""
    root = tmp_path / "AMASS"
    src = shared_data / "amass" / "amass_sample.npz"
    for sub, subject, take in (("CMU", "01", "01_01"), ("CMU", "01", "01_02"), ("BMLrub", "rub001", "0001_walk")):
        folder = root / sub / subject
        folder.mkdir(parents=True, exist_ok=True)
        d = dict(np.load(src, allow_pickle=False))
        cut = {"01_01": 0, "01_02": 200, "0001_walk": 100}[take]  # three different takes
        d = {k: (v[cut:] if k in ("poses", "trans", "dmpls", "marker_data") else v) for k, v in d.items()}
        np.savez(folder / f"{take}_poses.npz", **d)
        np.savez(folder / "shape.npz", betas=d["betas"], gender=d["gender"])
    (root / "CMU" / "cmu_CMU_data.csv").write_bytes((shared_data / "bvh" / "cmu_iclone_CMU_data.csv").read_bytes())
    m = build([root], tmp_path / "out", progress=False, workers=0)
    report = json.loads((mf.snapshot(tmp_path / "out") / mf.REPORT).read_text())
    # the two shape.npz and the CMU description table: companions, never listed as unread
    assert m["totals"]["failed"] == 0 and report["ignored"] == [] and m["totals"]["companion_files"] == 3
    labels = {json.loads(r["meta_json"])["take_id"]: r["label"] for r in mf.read_table(tmp_path / "out").to_pylist()}
    assert (
        labels["CMU/01/01_01"] == "playground - forward jumps, turn around"
        and labels["CMU/01/01_02"] == "playground - climb"
        and labels["BMLrub/rub001/0001_walk"] is None
    )
    rows = mf.read_table(tmp_path / "out").to_pylist()
    got = {json.loads(r["meta_json"])["take_id"]: (r["dataset"], r["subject"], r["split"]) for r in rows}
    assert got["CMU/01/01_01"][:2] == ("CMU", "01") and got["BMLrub/rub001/0001_walk"][:2] == ("BMLrub", "rub001")
    assert got["CMU/01/01_01"][2] == got["CMU/01/01_02"][2] == "train"  # AMASS's split: CMU trains
    assert m["split"]["official_groups"] == 2
    assert smpl.amass_split("HumanEva") == "val" and smpl.amass_split("Transitions_mocap") == "test"
    assert smpl.amass_split("BMLmovi") == "train" and smpl.amass_split("MyLab") is None


def test_video_mocap_parameters_one_track_a_person(shared_data, tmp_path):
    """global_orient/body_pose/transl per frame (persons x T x ...), Y-up world or camera frame:
    the same motion read through either layout gives the same joints."""
    d = np.load(shared_data / "amass" / "amass_sample.npz", allow_pickle=False)
    poses, trans = d["poses"][:240:4], d["trans"][:240:4]  # 30 fps
    to_y = Rotation.from_matrix(smpl.Z_UP_TO_Y_UP)
    go = (to_y * Rotation.from_rotvec(poses[:, :3])).as_rotvec()  # the body turned into Y up
    body = poses[:, 3:66]
    rest = smpl_body.MEAN_REST
    transl = (trans + rest[0]) @ smpl.Z_UP_TO_Y_UP.T - rest[0]  # pelvis where it was
    shifted = transl + np.array([1.0, 0.0, 0.0])
    np.savez(
        tmp_path / "two.npz",
        global_orient=np.stack([go, go]),
        body_pose=np.stack([body, body]),
        transl=np.stack([transl, shifted]),
        fps=np.float64(30.0),
        frame=np.str_("world"),
    )
    cam = (Rotation.from_matrix(smpl.CAMERA_TO_Y_UP) * Rotation.from_rotvec(go)).as_rotvec()
    cam_t = (transl + rest[0]) @ smpl.CAMERA_TO_Y_UP.T - rest[0]
    np.savez(
        tmp_path / "cam.npz",
        global_orient=cam,
        body_pose=body.reshape(-1, 21, 3),
        transl=cam_t,
        fps=np.float64(30.0),
        frame=np.str_("camera"),
    )
    amass = next(smpl.read_takes(shared_data / "amass" / "amass_sample.npz"))
    two = list(smpl.read_takes(tmp_path / "two.npz"))
    one = next(smpl.read_takes(tmp_path / "cam.npz"))
    assert [t.provenance.track for t in two] == [0, 1] and two[0].provenance.group_id == two[1].provenance.group_id
    for name in ("Hips", "LeftHand", "RightFoot", "Head"):
        np.testing.assert_allclose(two[0].points[name], amass.points[name][:240:4], atol=1e-6)
        np.testing.assert_allclose(two[1].points[name] - two[0].points[name], np.tile([1.0, 0, 0], (60, 1)), atol=1e-9)
        np.testing.assert_allclose(one.points[name], two[0].points[name], atol=1e-6)
    m = build([tmp_path / "two.npz", tmp_path / "cam.npz"], tmp_path / "out", progress=False, workers=0)
    assert m["totals"]["ok"] == 2 and validate_table(mf.read_table(tmp_path / "out")) == []


def test_a_users_body_model_gives_the_subjects_joints(shared_data, tmp_path):
    """--body-model: J = J_regressor (v_template + shapedirs betas), read without pickle; the
    clips record which shape was used, and the model is part of the build's cache key."""
    rng = np.random.default_rng(0)
    V, B = 60, 10
    v_template = rng.normal(0, 0.3, (V, 3))
    shapedirs = rng.normal(0, 0.01, (V, 3, B))
    J_regressor = np.zeros((24, V))
    # each joint the mean of two vertices placed around the template joint: the regressor
    # gives back the mean-shape template at betas = 0
    for j in range(24):
        v_template[2 * j] = smpl_body.MEAN_REST[j] + 0.01
        v_template[2 * j + 1] = smpl_body.MEAN_REST[j] - 0.01
        J_regressor[j, [2 * j, 2 * j + 1]] = 0.5
    np.savez(tmp_path / "model.npz", v_template=v_template, shapedirs=shapedirs, J_regressor=J_regressor)
    model = smpl_body.load_body_model(tmp_path / "model.npz")
    np.testing.assert_allclose(smpl_body.rest_joints(model, np.zeros(B))[:22], smpl_body.MEAN_REST[:22], atol=1e-12)
    betas = np.load(shared_data / "amass" / "amass_sample.npz")["betas"]
    expect = J_regressor @ (v_template + shapedirs @ betas[:B])
    np.testing.assert_allclose(smpl_body.rest_joints(model, betas)[:22], expect[:22], atol=1e-12)
    take = next(smpl.read_takes(shared_data / "amass" / "amass_sample.npz", body_model=tmp_path / "model.npz"))
    assert take.provenance.meta["body_shape"] == "betas applied to the body model model.npz"
    np.savez(
        tmp_path / "pickled.npz",
        v_template=np.array([object()], dtype=object),
        shapedirs=shapedirs,
        J_regressor=J_regressor,
    )
    with pytest.raises(AdapterError, match="pickle"):
        smpl_body.load_body_model(tmp_path / "pickled.npz")


def test_bad_files_are_refused_by_name(shared_data, tmp_path):
    good = dict(np.load(shared_data / "amass" / "amass_sample.npz", allow_pickle=False))
    np.savez(tmp_path / "objects.npz", poses=np.array([{"a": 1}], dtype=object), trans=np.zeros((1, 3)))
    np.savez(tmp_path / "width.npz", **{**good, "poses": good["poses"][:, :60]})
    np.savez(tmp_path / "norate.npz", **{k: v for k, v in good.items() if k != "mocap_framerate"})
    np.savez(tmp_path / "nan.npz", **{**good, "trans": np.full_like(good["trans"], np.nan)})
    np.savez(tmp_path / "shape.npz", betas=good["betas"])
    (tmp_path / "cut.npz").write_bytes((shared_data / "amass" / "amass_sample.npz").read_bytes()[:5000])
    assert adapter_for(tmp_path / "cut.npz") is None  # a damaged zip: listed, not claimed
    assert adapter_for(tmp_path / "shape.npz") is None and adapter_for(tmp_path / "objects.npz") is smpl.ADAPTER
    for name, why in (
        ("objects.npz", "pickle"),
        ("width.npz", "expected T x 66"),
        ("norate.npz", "no frame rate"),
        ("nan.npz", "non-finite"),
    ):
        with pytest.raises(AdapterError, match=why) as e:
            list(smpl.read_takes(tmp_path / name))
        assert name in str(e.value)
    m = build([tmp_path], tmp_path.with_name(tmp_path.name + "_out"), progress=False, workers=0)
    failed = {Path(i["path"]).name for i in m["inputs"] if i["status"] == "failed"}
    assert {"objects.npz", "width.npz", "norate.npz", "nan.npz"} <= failed
    ignored = json.loads((mf.snapshot(tmp_path.with_name(tmp_path.name + "_out")) / mf.REPORT).read_text())["ignored"]
    assert any(p.endswith("cut.npz") for p in ignored) and m["totals"]["companion_files"] == 1  # shape.npz


def test_the_sample_writer_round_trips(tmp_path):
    """The sample corpus's AMASS takes (written from canonical motions on the mean template) read
    back to the motion: limb directions exact, world rotations within a few degrees."""
    from animgan.core.motion import Take
    from animgan.ops import kinematics
    from animgan.ops.clips import take_to_clips
    from animgan.pipeline.sample_corpus import motions

    limbs = [
        sk.INDEX[n]
        for n in (
            "LeftUpLeg",
            "LeftLeg",
            "RightUpLeg",
            "RightLeg",
            "LeftArm",
            "LeftForeArm",
            "RightArm",
            "RightForeArm",
        )
    ]
    for m in [m for m in motions() if m.name.endswith(smpl_samples.SAMPLE_TAKE)][:3]:
        path, shape, side = smpl_samples.write_sample(m, tmp_path)
        assert path.parent.parent.name == "SampleSet" and shape.name == "shape.npz"
        take = next(smpl.read_takes(path))
        assert (take.provenance.label, take.provenance.subject) == (m.label, m.subject)
        truth = m.points()
        for a, b in (
            ("LeftArm", "LeftForeArm"),
            ("RightForeArm", "RightHand"),
            ("LeftUpLeg", "LeftLeg"),
            ("RightLeg", "RightFoot"),
        ):
            assert (
                np.degrees(
                    np.nanmax(
                        np.arccos(
                            np.clip(
                                np.sum(_unit(take.points[b] - take.points[a]) * _unit(truth[b] - truth[a]), -1), -1, 1
                            )
                        )
                    )
                )
                < 0.01
            )
        got = take_to_clips(take)[0]
        ref = take_to_clips(Take(points=truth, times=m.times, source_fps=m.fps, provenance=take.provenance))[0]
        ga = kinematics.global_rotations(got.rotations.astype(np.float64))
        gb = kinematics.global_rotations(ref.rotations.astype(np.float64))
        cos = (np.trace(np.einsum("tjik,tjil->tjkl", ga, gb), axis1=-2, axis2=-1) - 1) / 2
        err = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        assert np.median(err) < 2.0 and np.percentile(err[:, limbs], 90) < 3.0, (m.name, np.median(err, 0))


@pytest.mark.blender
def test_exported_amass_clip_imports_in_blender_upright_on_the_floor_on_the_markers(amass_build, shared_data, tmp_path):
    """An AMASS clip exported as BVH (`animgan export-bvh`) and imported by Blender's own BVH
    importer stands upright with its feet on the floor, its limbs along the file's markers."""
    import shutil as _shutil

    if _shutil.which("blender") is None:
        pytest.skip("blender is not installed")
    from test_blender import TO_BLENDER, blender_import

    from animgan.cli import main

    out, _ = amass_build
    row = next(
        r
        for r in mf.read_table(out).to_pylist()
        if r["source_path"].endswith("amass_sample.npz") and r["clip_index"] == 0
    )
    f = tmp_path / "amass.bvh"
    assert main(["export-bvh", str(out), "--id", row["seq_id"], "-o", str(f)]) == 0
    heads, _, _ = blender_import(f)  # (T, 21, 3) in Blender's Z-up axes
    assert len(heads) == row["n_frames"]
    z = heads[..., 2]
    assert np.median(z[:, sk.INDEX["Head"]] - z[:, sk.INDEX["Hips"]]) > 0.4  # upright in Blender
    feet = z[:, list(sk.FOOT_JOINTS)]
    assert abs(np.median(feet.min(1))) < 0.03 and feet.min() > -0.021  # on its floor
    pos = heads @ TO_BLENDER  # back to Y up
    markers = marker_directions(
        shared_data / "amass" / "amass_sample.npz", row["start_time"] + np.arange(len(pos)) / row["fps"]
    )
    err = _yaw_aligned(
        lambda turn: {
            bone: _angle(pos[:, sk.INDEX[bone[1]]] - pos[:, sk.INDEX[bone[0]]], v @ turn.T)
            for bone, v in markers.items()
        }
    )
    assert all(np.nanmedian(e) < 12.0 for e in err.values()), {k: np.nanmedian(e) for k, e in err.items()}


def test_a_zip_bomb_is_refused_before_it_unpacks(tmp_path):
    """An .npz whose members unpack to over 100x its size (and 64 MB) is refused from the zip
    directory alone."""
    np.savez_compressed(
        tmp_path / "bomb.npz",
        poses=np.zeros((100_000, 156)),
        trans=np.zeros((100_000, 3)),
        mocap_framerate=np.float64(120.0),
    )
    assert (tmp_path / "bomb.npz").stat().st_size < 1 << 20
    with pytest.raises(AdapterError, match="zip bomb"):
        list(smpl.read_takes(tmp_path / "bomb.npz"))


class NotATensor:
    """An object a torch file may pickle, which weights_only loading must refuse."""


def test_torch_files_of_smpl_parameters_load_as_tensors_only(shared_data, tmp_path):
    """GVHMR-style `.pt` (smpl_params_global / smpl_params_incam) through
    torch.load(weights_only=True): the same joints as the .npz layout; a file holding other
    objects is refused, and another model's checkpoint is not claimed."""
    torch = pytest.importorskip("torch")
    d = np.load(shared_data / "amass" / "amass_sample.npz", allow_pickle=False)
    poses, trans = d["poses"][:240:4], d["trans"][:240:4]
    go = (Rotation.from_matrix(smpl.Z_UP_TO_Y_UP) * Rotation.from_rotvec(poses[:, :3])).as_rotvec()
    transl = (trans + smpl_body.MEAN_REST[0]) @ smpl.Z_UP_TO_Y_UP.T - smpl_body.MEAN_REST[0]
    params = {
        "global_orient": torch.tensor(go),
        "body_pose": torch.tensor(poses[:, 3:66]),
        "transl": torch.tensor(transl),
        "betas": torch.zeros(60, 10),
    }
    torch.save(
        {"smpl_params_global": params, "smpl_params_incam": params, "K_fullimg": torch.eye(3)},
        tmp_path / "hmr4d_results.pt",
    )
    (tmp_path / "hmr4d_results.labels.json").write_text(json.dumps({"fps": 30, "label": "walk"}))
    np.savez(tmp_path / "same.npz", global_orient=go, body_pose=poses[:, 3:66], transl=transl, fps=np.float64(30.0))
    assert adapter_for(tmp_path / "hmr4d_results.pt") is smpl.ADAPTER
    pt, npz = next(smpl.read_takes(tmp_path / "hmr4d_results.pt")), next(smpl.read_takes(tmp_path / "same.npz"))
    assert pt.source_fps == 30.0 and pt.provenance.label == "walk" and pt.provenance.meta["up_axis"] == "y"
    for name in ("Hips", "LeftHand", "RightFoot", "HeadTop"):
        np.testing.assert_allclose(pt.points[name], npz.points[name], atol=1e-9)
    torch.save({"smpl_params_global": params, "extra": NotATensor()}, tmp_path / "objects.pt")
    with pytest.raises(AdapterError, match="pickled Python objects .*NotATensor.*will not unpickle"):
        list(smpl.read_takes(tmp_path / "objects.pt"))
    torch.save({"conv.weight": torch.zeros(3, 3)}, tmp_path / "model.pt")
    assert adapter_for(tmp_path / "model.pt") is None
    (tmp_path / "hmr4d_results.labels.json").unlink()
    with pytest.raises(AdapterError, match="no frame rate"):
        list(smpl.read_takes(tmp_path / "hmr4d_results.pt"))
