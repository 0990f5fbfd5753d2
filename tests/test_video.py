"""Video adapter: BlazePose geometry (pure functions), model checks, and real videos end to end.

Over 400 lines: the real-video tests share module-scoped fixtures (each decodes and runs the
pose models once, tens of seconds), which pytest can only share within one file."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from animgan.adapters import blazepose_geometry as bg
from animgan.adapters import video, video_frames
from animgan.adapters import video_models as vm
from animgan.adapters import video_pose as vp
from animgan.adapters.base import AdapterError, adapter_for
from animgan.core import skeleton as sk
from animgan.core.motion import Take
from animgan.ops import clips as clipops
from animgan.ops import fidelity
from animgan.ops import tracks as trackops

cv2 = pytest.importorskip("cv2")


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="session")
def models_dir(shared_data) -> Path:
    pytest.importorskip("onnxruntime")
    d = shared_data.parent / "models"
    if not all((d / n).is_file() for n in (vm.DETECTOR, vm.LANDMARK["lite"])):
        pytest.skip(f"BlazePose models not present in {d}")
    return d


@pytest.fixture(scope="session")
def videos(shared_data) -> Path:
    d = shared_data / "video"
    if not (d / "hybrik_taiji.mp4").is_file():
        pytest.skip("videos not present")
    return d


@pytest.fixture(scope="session")
def taiji(models_dir, videos) -> tuple[list[Take], dict]:
    stats: dict = {}
    takes = list(video.read_takes(videos / "hybrik_taiji.mp4", models_dir=models_dir, max_seconds=8.0, stats=stats))
    return takes, stats


# ------------------------------------------------------------------------------ pure geometry
def test_anchors_layout():
    a = bg.ssd_anchors()
    assert a.shape == (2254, 2)
    np.testing.assert_allclose(a[0], a[1])  # 2 anchors per stride-8 cell
    np.testing.assert_allclose(a[0], [0.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(a[2], [1.5 / 28, 0.5 / 28])  # row-major: x moves first
    np.testing.assert_allclose(a[28 * 28 * 2], [0.5 / 14, 0.5 / 14])
    np.testing.assert_allclose(a[-6:], np.tile([6.5 / 7, 6.5 / 7], (6, 1)))


def test_decode_and_weighted_nms():
    raw = np.zeros((2254, 12))
    logits = np.full(2254, -10.0)
    # two overlapping hits on neighbouring anchors (one person) and one far away (another)
    for i, dx in ((700, 0.0), (702, 2.0), (100, 0.0)):
        logits[i] = 3.0
        raw[i, :4] = (dx, 0.0, 40.0, 40.0)
        raw[i, 4:8] = (0.0, 30.0, 0.0, -60.0)
    boxes, kps, scores = bg.decode_detections(raw, logits)
    assert len(scores) == 3
    np.testing.assert_allclose(boxes[:, 2:], 40 / 224)
    np.testing.assert_allclose(kps[:, 0] - bg.ANCHORS[[100, 700, 702]], [[0, 30 / 224]] * 3, atol=1e-9)
    np.testing.assert_allclose(kps[:, 1] - bg.ANCHORS[[100, 700, 702]], [[0, -60 / 224]] * 3, atol=1e-9)
    b, k, s = bg.weighted_nms(boxes, kps, scores)
    assert len(s) == 2
    expected = (bg.ANCHORS[700, 0] + bg.ANCHORS[702, 0] + 2 / 224) / 2  # equal scores: the plain mean
    assert np.min(np.abs(b[:, 0] - expected)) < 1e-9
    assert np.min(np.abs(b[:, 0] - bg.ANCHORS[100, 0])) < 1e-9


def test_crop_geometry_round_trip():
    up = bg.crop_from_points([600, 400], [600, 100])
    assert up.angle == pytest.approx(0.0) and up.side == pytest.approx(2 * 300 * 1.25)
    lying = bg.crop_from_points([600, 400], [900, 400])  # head to the frame's right
    assert lying.angle == pytest.approx(np.pi / 2)
    pts = np.random.default_rng(0).uniform(0, 256, (39, 2))
    for crop in (up, lying, bg.Crop(10.0, 20.0, 77.0, -2.5)):
        m = bg.crop_matrix(crop)
        frame = bg.crop_to_frame(pts, crop)
        back = frame @ m[:, :2].T + m[:, 2]
        np.testing.assert_allclose(back, pts, atol=1e-9)
    # the crop's top centre lands on the scale point side: up in the crop is towards the head
    np.testing.assert_allclose(bg.crop_to_frame([[128, 0]], lying)[0], [600 + 375, 400], atol=1e-9)


def test_warp_crop_samples_the_frame():
    rgb = np.zeros((300, 400, 3), np.uint8)
    rgb[100:200, 150:250] = 255
    x = bg.warp_crop(rgb, bg.Crop(200.0, 150.0, 100.0, 0.0))
    assert x.shape == (1, 256, 256, 3) and x.dtype == np.float32
    assert x[0, 20:236, 20:236].min() > 0.99  # the white square fills the crop


def test_letterbox_maps_back():
    x, lb = bg.letterbox(np.zeros((720, 1280, 3), np.uint8))
    assert x.shape == (1, 224, 224, 3) and x.min() == -1.0
    np.testing.assert_allclose(lb.to_pixels([[0.5, 0.5], [0.0, 0.0]]), [[640, 360], [0, -280]], atol=1.0)


def test_associate_one_to_one():
    tracks = np.array([[100, 100, 50, 50], [300, 100, 50, 50]], float)
    dets = np.array([[305, 100, 50, 50], [102, 98, 50, 50], [700, 700, 50, 50]], float)
    assert sorted(vp.associate(tracks, dets)) == [(0, 1), (1, 0)]


# ------------------------------------------------------------------------------ landmarks -> points
def test_smoothing_has_no_lag():
    t = np.linspace(0, 3, 31)
    quad = np.stack([t**2, -t, 0.5 * t], axis=1)
    np.testing.assert_allclose(trackops.smooth(quad, 5), quad, atol=1e-9)  # order 2 keeps a parabola exactly
    noisy = quad + np.random.default_rng(1).normal(0, 0.02, quad.shape)
    noisy[10:12] = np.nan
    out = trackops.smooth(noisy, 5)
    assert np.isnan(out[10:12]).all() and np.isfinite(out[:10]).all()
    assert np.abs(out[13:] - quad[13:]).mean() < np.abs(noisy[13:] - quad[13:]).mean()


def test_present_runs_cut_long_gaps():
    t = np.arange(30) / 10.0
    seen = np.ones(30, bool)
    seen[5:8] = False  # 0.4 s gap: bridged
    seen[15:28] = False  # 1.4 s gap: cut
    assert clipops.present_runs(seen, t, 1.0) == [(0, 15), (28, 30)]


def test_weak_perspective_root_recovers_position():
    rng = np.random.default_rng(2)
    world = rng.normal(0, 0.4, (4, 39, 3))
    world[:, 23], world[:, 24] = (0.1, 0.0, 0.0), (-0.1, 0.0, 0.0)  # hips centred on the origin
    hip = np.array([[0.5, 0.2, 3.0], [-0.4, 0.1, 4.0], [0.0, 0.0, 2.5], [1.0, -0.3, 5.0]])
    w, h, f = 1280, 720, 1280 / (2 * np.tan(np.radians(30)))
    # weak perspective: every point at the hip's depth
    xy = (world[..., :2] + hip[:, None, :2]) * f / hip[:, None, 2:3] + [w / 2, h / 2]
    got = video.weak_perspective_root(xy, world, np.ones((4, 39), bool), w, h, 60.0)
    np.testing.assert_allclose(got, hip, rtol=1e-9, atol=1e-9)


def test_body_points_are_y_up_and_not_mirrored():
    """A person facing the camera in BlazePose's axes (x right, y down, z away): their left
    shoulder is at image +x.  In the canonical frame they must face +Z with their left at +X."""
    w = np.zeros((1, 39, 3))
    w[0, 11], w[0, 12] = (0.2, -0.5, 0.0), (-0.2, -0.5, 0.0)  # shoulders (up = -y)
    w[0, 23], w[0, 24] = (0.1, 0.0, 0.0), (-0.1, 0.0, 0.0)
    w[0, 7], w[0, 8], w[0, 0] = (0.08, -0.7, 0.0), (-0.08, -0.7, 0.0), (0.0, -0.7, -0.1)  # nose nearer the camera
    p = video.body_points(w, None)
    up = p["Neck"] - p["Hips"]
    assert up[0, 1] > 0
    forward = np.cross(p["LeftUpLeg"] - p["RightUpLeg"], up)  # canonical: X (left) x Y (up) = Z (forward)
    assert np.dot(forward[0], p["HeadFront"][0] - p["Head"][0]) > 0
    assert p["LeftArm"][0, 0] > p["RightArm"][0, 0]


def test_complete_runs_drops_optional_points_with_long_gaps():
    t = np.arange(20) / 10.0
    pts = {n: np.zeros((20, 3)) for n in video.POINT_LANDMARKS}
    pts["LeftToeBase"][12:] = np.nan  # missing at the end: cannot be bridged
    pts["LeftHand"][3:5] = np.nan  # required, 0.3 s: bridged later by the shared stage
    pts["RightFoot"][8:17] = np.nan  # required, 1 s: cut
    runs = list(video.complete_runs(pts, t))
    assert [(c, d) for c, d, _, _ in runs] == [(0, 8), (17, 20)]
    assert runs[0][3] == [] and "LeftToeBase" in runs[1][3]


# ------------------------------------------------------------------------------ files and models
def _write_video(path: Path, n: int, fps: float) -> None:
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (64, 48))
    assert wr.isOpened()
    for i in range(n):
        wr.write(np.full((48, 64, 3), i % 256, np.uint8))
    wr.release()


def test_sample_frames_by_time(tmp_path):
    p = tmp_path / "ramp.avi"
    _write_video(p, 60, 24.0)
    cap, fps, w, h, n = video_frames.open_video(p)
    info: dict = {}
    got = list(video_frames.sample_frames(cap, fps, 10.0, None, info))
    times = np.array([t for t, _ in got])
    assert (fps, w, h) == (24.0, 64, 48)
    assert len(got) == 25 and info["grabbed"] == 60  # 2.5 s at 10 fps; every frame grabbed
    assert np.diff(times).max() <= 3 / 24 + 1e-9 and np.diff(times).mean() == pytest.approx(0.1, abs=0.01)
    assert got[0][1].shape == (48, 64, 3)
    cap.release()
    cap, fps, *_ = video_frames.open_video(p)
    assert len(list(video_frames.sample_frames(cap, fps, 10.0, 1.0, {}))) == 10  # max_seconds
    cap.release()


@pytest.mark.parametrize("content", [b"", b"\x00\x00\x00\x18ftypmp42 this is not a video" * 50])
def test_garbage_video_is_an_adapter_error(tmp_path, content, models_dir):
    p = tmp_path / "broken.mp4"
    p.write_bytes(content)
    with pytest.raises(AdapterError) as e:
        list(video.read_takes(p, models_dir=models_dir))
    assert str(p) in str(e.value)


def test_wrong_model_file_is_refused(tmp_path, models_dir, videos):
    d = tmp_path / "models"
    d.mkdir()
    (d / vm.DETECTOR).write_bytes(b"definitely not an onnx model")
    shutil.copy(models_dir / vm.LANDMARK["lite"], d / vm.LANDMARK["lite"])
    with pytest.raises(AdapterError, match="sha256"):
        list(video.read_takes(videos / "mmpose_demo.mp4", models_dir=d))


def test_vouched_model_with_wrong_tensors_is_refused(tmp_path, models_dir, videos):
    """A file listed in a local SHA256SUMS (as `fetch` writes) must still be BlazePose."""
    d = tmp_path / "models"
    d.mkdir()
    shutil.copy(models_dir / vm.LANDMARK["lite"], d / vm.DETECTOR)  # a real model, the wrong one
    shutil.copy(models_dir / vm.LANDMARK["lite"], d / vm.LANDMARK["lite"])
    (d / vm.SUMS_FILE).write_text(f"{vm.sha256_of(d / vm.DETECTOR)}  {vm.DETECTOR}\n")
    with pytest.raises(AdapterError, match="not BlazePose"):
        vp.PoseModels(d)


def test_missing_models_say_what_to_run(tmp_path, monkeypatch):
    monkeypatch.delenv(vm.ENV_VAR, raising=False)
    monkeypatch.setattr(vm, "search_dirs", lambda models_dir=None: [tmp_path])
    with pytest.raises(AdapterError, match="animgan models fetch"):
        vp.PoseModels(tmp_path)


def test_model_search_order(tmp_path, monkeypatch):
    a, b = tmp_path / "a", tmp_path / "b"
    monkeypatch.setenv(vm.ENV_VAR, str(b))
    dirs = vm.search_dirs(a)
    assert dirs[:2] == [a, b] and dirs[2] == Path("~/.cache/animgan/models").expanduser()
    b.mkdir()
    (b / vm.DETECTOR).write_bytes(b"x")
    assert vm.find_model(vm.DETECTOR, a) == b / vm.DETECTOR
    (b / vm.SUMS_FILE).write_text(f"{'ab' * 32}  {vm.DETECTOR}\n")
    assert vm.trusted_sha256(b / vm.DETECTOR) == {vm.KNOWN_SHA256[vm.DETECTOR], "ab" * 32}


def test_sessions_are_created_once(models_dir):
    m1, m2 = vp.PoseModels(models_dir), vp.PoseModels(models_dir)
    assert m1.detector is m2.detector and m1.landmark is m2.landmark
    assert vp.PoseModels(models_dir, threads=1).detector is not m1.detector


def test_registered_for_video_files():
    assert adapter_for(Path("clip.mp4")).name == "video"
    assert adapter_for(Path("clip.MOV")).name == "video"


def test_manual_steps_name_the_packages(capsys):
    from animgan.cli import main

    assert main(["models", "manual"]) == 0
    out = capsys.readouterr().out
    assert vm.MEDIAPIPE_WHEEL in out and vm.NPM_POSE in out


# ------------------------------------------------------------------------------ real videos
def test_taiji_gives_validated_upright_clips(taiji):
    from animgan.pipeline.rows import clips_to_table
    from animgan.schemas.shards import validate_table

    takes, stats = taiji
    assert len(takes) >= 1
    take = takes[0]
    assert stats["sampled"] == pytest.approx(80, abs=2) and stats["frames_read"] == pytest.approx(8 * 23.976, abs=2)
    assert stats["calls"]["landmark"] == stats["sampled"]  # one person, one landmark call a frame
    m = take.provenance.meta
    assert take.provenance.source == "video" and take.provenance.dataset == "video"
    assert m["video_fps"] == pytest.approx(23.976, abs=1e-3) and (m["width"], m["height"]) == (1280, 720)
    assert m["frame_count"] == 412 and m["frame_range"][0] == 0 and m["frame_range"][1] >= 180
    assert m["mean_visibility"] > 0.8
    clips = clipops.take_to_clips(take)
    table = clips_to_table(clips)
    assert validate_table(table) == []
    jp = np.concatenate([c for c in _joint_positions(table)])
    head, hips = jp[:, sk.INDEX["Head"]], jp[:, sk.INDEX["Hips"]]
    assert (head[:, 1] - hips[:, 1] > 0.4).all()  # upright every frame
    feet = jp[:, list(sk.FOOT_JOINTS), 1].min(axis=1)
    # on the ground: within what monocular foot noise and the canonical proportions allow
    # (normalise puts the clip's single lowest foot at 0; measured median 0.07-0.08 m)
    assert np.median(feet) < 0.12 and feet.max() < 0.25
    # canonical left is +X once the clip faces +Z (normalised at its first frame)
    left, right = jp[0, sk.INDEX["LeftArm"]], jp[0, sk.INDEX["RightArm"]]
    assert left[0] - right[0] > 0.2


def _joint_positions(table):
    for row in table.column("joint_positions").to_pylist():
        yield np.asarray(row, np.float32).reshape(-1, sk.N_JOINTS, 3)


def test_taiji_facing_matches_the_face(taiji):
    """Handedness check on the points themselves: (left hip - right hip) x up must point where
    the nose points, or left and right were mirrored."""
    p = taiji[0][0].points
    up = p["Neck"] - p["Hips"]
    forward = np.cross(p["LeftUpLeg"] - p["RightUpLeg"], up)
    face = p["HeadFront"] - p["Head"]
    ok = np.sum(forward * face, axis=1) > 0
    assert ok[np.isfinite(forward).all(1) & np.isfinite(face).all(1)].mean() > 0.95
    assert np.nanmedian(up[:, 1] / np.linalg.norm(up, axis=1)) > 0.9


def test_taiji_bone_directions(taiji):
    take = taiji[0][0]
    filled = Take(
        {k: clipops.fill_gaps(v, take.times) for k, v in take.points.items()},
        take.times,
        take.source_fps,
        take.provenance,
    )
    err = np.concatenate(list(fidelity.bone_direction_errors(filled).values()))
    err = err[np.isfinite(err)]
    assert np.median(err) < 10 and np.percentile(err, 90) < 20


def test_multi_person_gives_two_tracks(models_dir, videos):
    takes = list(video.read_takes(videos / "mmhuman3d_multi_person_demo.mp4", models_dir=models_dir, max_seconds=2.0))
    assert len(takes) >= 2
    people = {t.provenance.meta["person"] for t in takes}
    assert len(people) >= 2 and [t.provenance.track for t in takes] == list(range(len(takes)))
    hips = [np.nanmean(t.points["Hips"], axis=0) for t in takes]
    assert np.linalg.norm(hips[0][[0, 2]] - hips[1][[0, 2]]) > 0.5  # two places, not one person twice
    for t in takes:
        assert clipops.take_to_clips(t)


def test_preview_png(tmp_path, models_dir, videos):
    pytest.importorskip("matplotlib")
    from animgan.adapters.video_preview import preview

    out = preview(videos / "mmpose_demo.mp4", tmp_path / "p.png", frames=2, models_dir=models_dir)
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 300 and img.shape[1] > 300
    assert img.std() > 10  # a picture, not a blank page


def test_sidecar_labels_and_dataset(tmp_path, models_dir, videos):
    d = tmp_path / "street_clips"
    d.mkdir()
    shutil.copy(videos / "mmpose_demo.mp4", d / "walk.mp4")
    (d / "walk.labels.json").write_text('{"label": "walk", "style": "casual", "subject": "s1", "text": ["a walk"]}')
    takes = list(video.read_takes(d / "walk.mp4", models_dir=models_dir))
    p = takes[0].provenance
    assert (p.dataset, p.label, p.style, p.subject, p.text) == ("street_clips", "walk", "casual", "s1", ["a walk"])
    assert p.meta["frame_count"] == 5 and p.meta["video_fps"] == 5.0 and p.meta["sample_fps"] == 5.0


def test_vouched_garbage_model_is_refused(tmp_path, models_dir):
    d = tmp_path / "models"
    d.mkdir()
    (d / vm.DETECTOR).write_bytes(b"\x08\x07garbage protobuf")
    shutil.copy(models_dir / vm.LANDMARK["lite"], d / vm.LANDMARK["lite"])
    (d / vm.SUMS_FILE).write_text(f"{vm.sha256_of(d / vm.DETECTOR)}  {vm.DETECTOR}\n")
    with pytest.raises(AdapterError, match="not a loadable ONNX model"):
        vp.PoseModels(d)


class _Scene:
    """Stand-in for PoseModels: people are points moving in a frame; the detector finds every
    one present, the landmark model finds the one inside its crop (hip centre + scale point)."""

    def __init__(self, where):
        self.where = where  # frame index -> {person: (x, y)}
        self.calls = {"detector": 0, "landmark": 0}

    def _crop(self, c):
        return bg.crop_from_points(c, (c[0], c[1] - 100.0))

    def detect(self, frame):
        self.calls["detector"] += 1
        return [(self._crop(np.array(c, float)), 0.9) for c in self.where(int(frame[0, 0, 0])).values()]

    def landmarks(self, frame, crop):
        self.calls["landmark"] += 1
        xy = np.zeros((39, 2))
        hits = [
            np.array(c, float)
            for c in self.where(int(frame[0, 0, 0])).values()
            if np.hypot(c[0] - crop.cx, c[1] - crop.cy) < crop.side / 4
        ]
        if hits:
            xy[33], xy[34] = hits[0], hits[0] - (0.0, 100.0)
        return vp.Landmarks(
            xy=xy,
            z=np.zeros(39),
            visibility=np.ones(39),
            presence=np.ones(39),
            world=np.zeros((39, 3)),
            score=1.0 if hits else 0.0,
            crop=crop,
        )


def test_tracking_follows_people_and_cuts_long_gaps():
    def where(k):
        people = {}
        if not 20 <= k < 36:  # A leaves for 1.6 s and comes back
            people["A"] = (200.0 + 3 * k, 400.0)
        if k >= 7:  # B walks in at frame 7
            people["B"] = (900.0, 400.0 - k)
        return people

    scene = _Scene(where)
    frames = ((k / 10.0, np.full((2, 2, 3), k, np.uint8)) for k in range(50))
    times, tracks = vp.track_people(frames, scene, max_people=4, detect_every=5, max_gap_s=1.0)
    assert len(times) == 50
    spans = sorted((tr.start, tr.start + len(tr.results), tr.n_good) for tr in tracks)
    # A until it left (track closed 1 s later), B from the first periodic detection after it
    # came (frame 10), A again from the first periodic detection after its return (frame 40)
    assert [s[0] for s in spans] == [0, 10, 40]
    assert spans[0][2] == 20 and spans[0][1] <= 32 and spans[1][2] == 40 and spans[2][2] == 10
    assert scene.calls["landmark"] < 50 * 2 + 12  # tracked, not re-detected, in between


def test_rotated_frame_gives_the_same_pose(models_dir, videos):
    """The rotated crop is what makes a lying person readable: a frame turned 90 degrees must
    give the same landmarks once turned back, and the same world pose."""
    m = vp.PoseModels(models_dir)
    cap = cv2.VideoCapture(str(videos / "hybrik_taiji.mp4"))
    ok, bgr = cap.read()
    cap.release()
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def pose(img):
        crop, _ = m.detect(img)[0]
        first = m.landmarks(img, crop)
        return crop, m.landmarks(img, bg.crop_from_points(first.xy[33], first.xy[34]))  # one tracking step

    _, a = pose(rgb)
    crop, b = pose(cv2.rotate(rgb, cv2.ROTATE_90_CLOCKWISE))  # frame (x, y) -> (h-1-y, x)
    assert crop.angle == pytest.approx(np.pi / 2, abs=0.15)
    back = np.stack([b.xy[:, 1], rgb.shape[0] - 1 - b.xy[:, 0]], axis=1)
    assert np.median(np.linalg.norm(back[:33] - a.xy[:33], axis=1)) < 8.0  # pixels, person ~600 px tall
    assert np.median(np.linalg.norm(b.world[:33] - a.world[:33], axis=1)) < 0.04  # metres
