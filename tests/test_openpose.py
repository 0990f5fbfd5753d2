"""OpenPose / Kinetics-skeleton adapter and the 2D -> 3D lifter (trained here on the sample corpus)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from animgan.adapters import openpose as op
from animgan.adapters import openpose_files
from animgan.adapters.base import AdapterError, adapter_for
from animgan.adapters.lifter import Lifter
from animgan.core import skeleton as sk
from animgan.ops import cameras, kinematics
from animgan.ops import clips as clipops
from animgan.ops import pose2d as P
from animgan.pipeline import lifting as L
from animgan.pipeline import rows
from animgan.schemas.shards import validate_table

TREADMILL = ("dme_treadmill_27", "dme_treadmill_32", "dme_treadmill_95")


@pytest.fixture(scope="session")
def tiny_lifter(sample_corpus, tmp_path_factory) -> tuple[Path, L.LifterReport]:
    """A small lifter trained on the BVH part of the sample corpus (a few seconds on one core)."""
    from animgan.pipeline.build import build

    out = tmp_path_factory.mktemp("lifter")
    build([sample_corpus / "bvh"], out / "shards", progress=False, workers=1)
    cfg = L.LifterConfig(hidden=256, blocks=1, epochs=12, cameras_per_frame=3, dropout=0.1)
    report = L.train_lifter([out / "shards"], out / "lifter.onnx", cfg=cfg, epochs=12, seed=0)
    return out / "lifter.onnx", report


# ------------------------------------------------------------------------------ helpers
def _camera(
    yaw_deg: float = 35.0, pitch_deg: float = 12.0, dist: float = 6.0, target=(0.0, 0.9, 0.0)
) -> cameras.Cameras:
    """One fixed camera (as random_cameras builds them, without jitter)."""
    t = np.asarray(target, float)[None]
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    c = t + dist * np.array([[np.cos(p) * np.sin(y), np.sin(p), np.cos(p) * np.cos(y)]])
    fwd = cameras.unit(t - c)
    right = cameras.unit(np.cross(fwd, P.UP))
    return cameras.Cameras(np.stack([right, np.cross(fwd, right), fwd], axis=1), c, np.array([800.0]))


def _motion(name: str = "walk_energetic_01"):
    from animgan.pipeline.sample_corpus import motions

    return next(m for m in motions(0) if m.name == name)


def _project(motion, cam: cameras.Cameras, seconds: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """COCO-18 pixels (T, 18, 2) of a sample motion, and its 26 canonical points (T, 26, 3)."""
    n = int(seconds * motion.fps)
    pts = kinematics.forward_kinematics(motion.rotations[:n], motion.root_position[:n], with_end_sites=True)
    coco = cameras.coco18_from_points(pts, motion.rotations[:n])
    uv = cam.project(coco[None])[0] + np.array([640.0, 360.0])
    return uv, pts


def _write_openpose(folder: Path, people_per_frame: list[list[np.ndarray]], body25: bool = False) -> list[Path]:
    """OpenPose --write_json files, one per frame, named as OpenPose names them."""
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for f, people in enumerate(people_per_frame):
        out = []
        for uv in people:
            kp = np.concatenate([uv, np.full((len(uv), 1), 0.9)], axis=1)
            if body25:
                b = np.zeros((25, 3))
                b[list(P.BODY25_TO_COCO18)] = kp
                b[8] = 0.5 * (kp[8] + kp[11])  # MidHip
                kp = b
            out.append({"person_id": [-1], "pose_keypoints_2d": [round(float(v), 3) for v in kp.ravel()]})
        p = folder / f"clip_{f:012d}_keypoints.json"
        p.write_text(json.dumps({"version": 1.3, "people": out}))
        files.append(p)
    return files


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)))


def _limb_errors(take, pts: np.ndarray, fps: float, cam: cameras.Cameras) -> np.ndarray:
    """Angle (deg) between the take's limb bones and the original's, seen in the upright camera frame."""
    up = cam.upright()[0]
    idx = np.clip(np.round(np.asarray(take.times) * fps).astype(int), 0, len(pts) - 1)
    orig = pts[idx] @ up.T
    errs = []
    for bone in sk.LIMB_BONES:
        src = take.points[bone.child] - take.points[bone.parent]
        ref = orig[:, sk.INDEX[bone.child]] - orig[:, sk.INDEX[bone.parent]]
        errs.append(_angles(src, ref))
    return np.stack(errs, axis=1)


def _clips_table(takes):
    clips = [c for t in takes for c in clipops.take_to_clips(t)]
    return clips, rows.clips_to_table(clips)


# ------------------------------------------------------------------------------ the lifter
def test_projection_and_targets_are_consistent():
    """The training targets are in the upright camera frame: a person the camera sees from the
    front faces +Z there, with their left at +X, and stands upright whatever the camera pitch."""
    m = _motion()
    pts = kinematics.forward_kinematics(m.rotations[:1], m.root_position[:1], with_end_sites=True)
    fwd = kinematics.global_rotations(m.rotations[:1])[0, 0] @ np.array([0, 0, 1.0])
    yaw = np.degrees(np.arctan2(fwd[0], fwd[2]))
    cam = _camera(yaw_deg=yaw, pitch_deg=25.0, target=pts[0, 0])
    up = cam.upright()[0]
    rel = (pts[0] - pts[0, 0]) @ up.T
    assert rel[sk.INDEX["Head"], 1] > 0.4  # upright
    assert rel[sk.INDEX["LeftUpLeg"], 0] > rel[sk.INDEX["RightUpLeg"], 0]  # left at +X
    toe = rel[sk.INDEX["LeftToeBase"]] - rel[sk.INDEX["LeftFoot"]]
    assert toe[2] > 0  # facing +Z, the camera
    uv = cam.project(cameras.coco18_from_points(pts, m.rotations[:1])[None])[0, 0]
    assert uv[P.KP["Nose"], 1] < uv[P.KP["RHip"], 1]  # image y is down
    assert uv[P.KP["LShoulder"], 0] > uv[P.KP["RShoulder"], 0]  # facing us: their left on our right


def test_normalise_2d_is_scale_and_translation_invariant():
    rng = np.random.default_rng(0)
    kp = np.concatenate([rng.uniform(100, 500, (4, 9, 18, 2)), np.ones((4, 9, 18, 1))], axis=-1)
    kp[0, 2, 5, 2] = 0.0
    a = P.normalise_2d(kp)
    moved = kp.copy()
    moved[..., :2] = kp[..., :2] * 3.0 + np.array([40.0, -7.0])
    assert a.shape == (4, 9, 56)
    np.testing.assert_allclose(P.normalise_2d(moved), a, atol=1e-5)
    assert a[0, 2, 5 * 3 + 2] == 0 and a[0, 2, 5 * 3] == 0  # dropped point: flag and position 0


def test_lifter_onnx_matches_torch(tmp_path):
    import torch

    cfg = L.LifterConfig(hidden=64, blocks=1, window=5)
    model = L.torch_model(cfg)
    model.eval()
    L.export_onnx(model, cfg, tmp_path / "l.onnx")
    lifter = Lifter(tmp_path / "l.onnx")
    assert (lifter.window, lifter.fps) == (5, P.FPS)
    x = np.random.default_rng(1).normal(size=(7, 5, 56)).astype(np.float32)
    with torch.no_grad():
        ref = model(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(lifter.run(x), ref, atol=1e-4)


def test_lifter_learns(tiny_lifter):
    path, report = tiny_lifter
    assert path.is_file() and path.with_suffix(".json").is_file()
    # Predicting the training set's mean pose scores 241 mm here (measured); the tiny lifter ~88 mm.
    assert report.eval_frames > 0 and report.mpjpe_clean_mm < 130.0, report


def test_not_a_lifter_is_an_adapter_error(tmp_path):
    bad = tmp_path / "lifter.onnx"
    bad.write_bytes(b"not onnx")
    files = _write_openpose(tmp_path / "clip", [[np.full((18, 2), 100.0)]] * 3)
    with pytest.raises(AdapterError, match="not a usable lifter"):
        list(op.read_takes(files[0], lifter=bad))
    with pytest.raises(AdapterError, match="animgan train-lifter"):
        list(op.read_takes(files[0], lifter=tmp_path / "missing.onnx"))


def test_lifter_found_by_env_var(tiny_lifter, tmp_path, monkeypatch):
    uv, _ = _project(_motion(), _camera())
    files = _write_openpose(tmp_path / "clip", [[u] for u in uv])
    monkeypatch.setenv(op.ENV_VAR, str(tiny_lifter[0]))
    assert len(list(op.read_takes(files[0]))) == 1


def test_lifter_found_through_the_environment_is_in_the_cache_key(tiny_lifter, tmp_path, monkeypatch):
    """$ANIMGAN_LIFTER pointed elsewhere, or the model file retrained in place: the build
    rebuilds the 2D clips with the model now found (before: the first model's clips were kept)."""
    from animgan.pipeline.build import build
    from animgan.schemas import manifest as mf

    uv, _ = _project(_motion(), _camera())
    _write_openpose(tmp_path / "clip", [[u] for u in uv])
    first, second = tmp_path / "first.onnx", tmp_path / "second.onnx"
    shutil.copy(tiny_lifter[0], first)
    cfg = L.LifterConfig(hidden=256, blocks=1, epochs=3, cameras_per_frame=3, dropout=0.1)
    L.train_lifter([tiny_lifter[0].parent / "shards"], second, cfg=cfg, epochs=3, seed=1)

    def rotations(out):
        return mf.read_table(out, columns=["rotations"]).column("rotations").to_pylist()

    out = tmp_path / "out"
    for model, fresh in ((first, "fresh_first"), (second, "fresh_second")):
        monkeypatch.setenv(op.ENV_VAR, str(model))
        build([tmp_path / "clip"], out, progress=False, workers=1)
        build([tmp_path / "clip"], tmp_path / fresh, progress=False, workers=1)
        assert rotations(out) == rotations(tmp_path / fresh)
    assert rotations(tmp_path / "fresh_first") != rotations(tmp_path / "fresh_second")
    monkeypatch.setenv(op.ENV_VAR, str(first))
    build([tmp_path / "clip"], out, progress=False, workers=1)
    shutil.copy(second, first)  # retrained in place
    build([tmp_path / "clip"], out, progress=False, workers=1)
    assert rotations(out) == rotations(tmp_path / "fresh_second")


# ------------------------------------------------------------------------------ the adapter
def test_sniff_claims_only_the_first_frame(tmp_path):
    uv, _ = _project(_motion(), _camera(), seconds=0.5)
    files = _write_openpose(tmp_path / "clip", [[u] for u in uv])
    claimed = [f for f in sorted((tmp_path / "clip").iterdir()) if adapter_for(f)]
    assert claimed == [files[0]]
    other = tmp_path / "clip" / "notes.json"
    other.write_text('{"hello": 1}')
    assert adapter_for(other) is None


def test_round_trip_coco18(tiny_lifter, tmp_path):
    """2D from a known camera -> OpenPose files -> adapter: limb directions close to the original's."""
    motion, cam = _motion(), _camera()
    uv, pts = _project(motion, cam)
    files = _write_openpose(tmp_path / "walk", [[u] for u in uv])
    takes = list(op.read_takes(files[0], lifter=tiny_lifter[0], fps=motion.fps))
    assert len(takes) == 1
    take = takes[0]
    assert take.provenance.meta["layout"] == "COCO-18" and take.provenance.meta["frame_files"] == len(files)
    err = _limb_errors(take, pts, motion.fps, cam)
    # the tiny test lifter (12 epochs, 1.5k frames) gets a median limb error of ~13 deg (measured)
    assert np.median(err) < 25.0, np.median(err, axis=0)
    clips, table = _clips_table(takes)
    assert clips and not validate_table(table)


def test_two_people_are_tracked_apart(tiny_lifter, tmp_path):
    """OpenPose's person order is not stable: shuffled people still come out as two whole tracks."""
    motion = _motion()
    a, pts = _project(motion, _camera())
    b = a + np.array([500.0, 20.0])
    rng = np.random.default_rng(3)
    frames = [[a[i], b[i]] if rng.random() < 0.5 else [b[i], a[i]] for i in range(len(a))]
    files = _write_openpose(tmp_path / "pair", frames, body25=True)
    takes = list(op.read_takes(files[0], lifter=tiny_lifter[0], fps=motion.fps))
    assert len(takes) == 2
    assert {t.provenance.meta["layout"] for t in takes} == {"BODY_25"}
    # each track keeps its side of the image (a swap between tracks would flip the sign)
    side = np.sign(takes[0].points["Hips"][:, 0] - takes[1].points["Hips"][:, 0])
    assert len(set(side)) == 1 and side[0] != 0


def test_kinetics_skeleton_json(tiny_lifter, tmp_path):
    motion, cam = _motion(), _camera(dist=8.0)
    uv, _ = _project(motion, cam)
    w, h = openpose_files.KINETICS_SIZE
    uv = (uv - np.array([640.0, 360.0])) * 0.25 + np.array([w / 2, h / 2])
    data = [
        {
            "frame_index": i + 1,
            "skeleton": [{"pose": [round(float(v), 4) for v in (uv[i] / (w, h)).ravel()], "score": [0.8] * 18}],
        }
        for i in range(len(uv))
    ]
    p = tmp_path / "kin" / "abc123.json"
    p.parent.mkdir()
    p.write_text(json.dumps({"data": data, "label": "walking the dog", "label_index": 391}))
    assert adapter_for(p).name == "openpose"
    takes = list(op.read_takes(p, lifter=tiny_lifter[0]))
    assert len(takes) == 1 and takes[0].provenance.label == "walking the dog"
    assert takes[0].provenance.source == "kinetics" and takes[0].provenance.meta["label_index"] == 391
    _, table = _clips_table(takes)
    assert not validate_table(table)


@pytest.mark.parametrize("case", ["malformed", "count", "nan", "text", "people"])
def test_bad_frame_files_name_the_file(tiny_lifter, tmp_path, case):
    uv, _ = _project(_motion(), _camera(), seconds=1.5)
    files = _write_openpose(tmp_path / case, [[u] for u in uv])
    bad = files[7]
    body = {
        "malformed": '{"people": [{"pose_keypoints_2d": [1, 2,',
        "count": json.dumps({"people": [{"pose_keypoints_2d": [1.0] * 51}]}),
        "nan": '{"people": [{"pose_keypoints_2d": [' + ", ".join(["NaN"] * 54) + "]}]}",
        "text": json.dumps({"people": [{"pose_keypoints_2d": ["1"] * 54}]}),
        "people": json.dumps({"people": {"0": 1}}),
    }[case]
    bad.write_text(body)
    reason = {
        "malformed": "malformed JSON",
        "count": "51 values",
        "nan": "non-finite",
        "text": "not a list of numbers",
        "people": 'no "people" list',
    }[case]
    with pytest.raises(AdapterError, match=re.escape(reason)) as e:
        list(op.read_takes(files[0], lifter=tiny_lifter[0]))
    assert e.value.path == str(bad)


def test_bad_kinetics_file(tiny_lifter, tmp_path):
    p = tmp_path / "k.json"
    p.write_text(json.dumps({"data": [{"frame_index": 1, "skeleton": [{"pose": [0.5] * 30, "score": [1] * 18}]}]}))
    with pytest.raises(AdapterError, match="36 and 18") as e:
        list(op.read_takes(p, lifter=tiny_lifter[0]))
    assert e.value.path == str(p)


# ------------------------------------------------------------------------------ shared data
def _style_from_sources(shared: Path, folder: str) -> str:
    rows_ = [ln for ln in (shared / "SOURCES.md").read_text().splitlines() if f"openpose/{folder}/000.json" in ln]
    m = re.search(r"clip style label from video name: (\S+)", rows_[0])
    return m.group(1)


@pytest.mark.parametrize("folder", TREADMILL)
def test_treadmill_folders(shared_data, tiny_lifter, tmp_path, folder):
    src = shared_data / "openpose" / folder
    if not src.is_dir():
        pytest.skip(f"{src} not present")
    # a copy, to give it the sidecar label the SOURCES row documents (the shared data is read-only)
    clip = tmp_path / folder
    shutil.copytree(src, clip)
    style = _style_from_sources(shared_data, folder)
    (clip / "labels.json").write_text(json.dumps({"style": style, "label": "walk"}))
    claimed = [f for f in sorted(src.iterdir()) if adapter_for(f)]
    assert claimed == [src / "000.json"]
    takes = list(op.read_takes(clip / "000.json", lifter=tiny_lifter[0]))
    assert len(takes) == 1  # the spurious extra detections are short tracks, dropped
    t = takes[0]
    assert t.provenance.style == style and t.provenance.meta["layout"] == "BODY_25"
    assert t.times[-1] - t.times[0] > 2.0  # 90 frames at 30 fps
    clips, table = _clips_table(takes)
    assert clips and not validate_table(table)
    for c in clips:
        j = kinematics.forward_kinematics(c.rotations, c.root_position)
        assert (j[:, sk.INDEX["Head"], 1] > j[:, 0, 1] + 0.3).all()  # upright


def test_a_frame_folder_build_lists_no_frame_file_as_unread(shared_data, tiny_lifter, tmp_path):
    """The later frame files of an OpenPose clip are its companions: counted, never listed as
    unreadable (they used to be: one line per frame)."""
    from animgan.pipeline.build import build
    from animgan.pipeline.ingest import Settings
    from animgan.schemas import manifest as mf

    src = shared_data / "openpose" / TREADMILL[0]
    if not src.is_dir():
        pytest.skip(f"{src} not present")
    shutil.copytree(src, tmp_path / "in" / src.name)
    m = build([tmp_path / "in"], tmp_path / "out", Settings(lifter=str(tiny_lifter[0])), progress=False, workers=0)
    frames = len(list(src.glob("*.json")))
    assert m["totals"]["ok"] == 1 and m["totals"]["companion_files"] == frames - 1
    assert json.loads((mf.snapshot(tmp_path / "out") / mf.REPORT).read_text())["ignored"] == []
