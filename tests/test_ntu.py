"""NTU RGB+D / Kinect v2 `.skeleton` adapter: real file, malformed files, noise filter, writer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from animgan.adapters import adapter_for, ntu
from animgan.adapters.base import AdapterError
from animgan.cli import main as cli
from animgan.core import skeleton as sk
from animgan.ops import clips, fidelity, kinematics, resample
from animgan.pipeline import sample_corpus as sc
from animgan.pipeline.samples import ntu as ntu_samples
from animgan.schemas import manifest as mf

REAL = "S001C001P001R001A001.skeleton"


@pytest.fixture(scope="module")
def real(shared_data) -> Path:
    return shared_data / "ntu" / REAL


def _reference_parse(text: str):
    """A plain line-by-line reader (the MATLAB reader's logic) to check the vectorised parser."""
    lines = text.split("\n")
    i, ids, frames, joints = 1, [], [], []
    for f in range(int(lines[0])):
        nb = int(lines[i])
        i += 1
        for _ in range(nb):
            ids.append(lines[i].split()[0])
            nj = int(lines[i + 1])
            joints.append([[float(x) for x in ln.split()] for ln in lines[i + 2 : i + 2 + nj]])
            frames.append(f)
            i += 2 + nj
    return ids, np.array(frames), np.array(joints)


# --------------------------------------------------------------------------------- real file
def test_parser_matches_reference_reader(real):
    text = real.read_text()
    skel = ntu.parse(text)
    ids, frames, joints = _reference_parse(text)
    assert skel.n_frames == 103 and len(skel.frames) == len(frames)
    np.testing.assert_array_equal(skel.frames, frames)
    np.testing.assert_array_equal(skel.joints, joints)
    assert list(skel.body_ids) == ids
    assert skel.body_ids[0] == "72057594037931101"  # 64-bit id kept exactly, not as float


def test_real_file_takes_and_clips(real):
    takes = list(ntu.read_takes(real))
    assert len(takes) == 1
    t = takes[0]
    p = t.provenance
    assert (p.source, p.dataset, p.label, p.subject, p.track, p.group_id) == (
        "ntu",
        "ntu-rgbd-120",
        "drink water",
        "P001",
        0,
        None,
    )
    m = p.meta
    assert (m["setup"], m["camera"], m["performer"], m["replication"], m["action"]) == (1, 1, 1, 1, 1)
    assert m["xsub_split"] == "train" and m["in_ntu60"] is True
    assert len(t.times) == 103 and np.allclose(np.diff(t.times), 1 / 30)
    # the file has inferred joints (trackingState 1) on the arms: counted, not discarded
    assert 0.05 < m["inferred_fraction"] < 0.5 and np.isfinite(t.points["LeftHand"]).all()
    # the camera looks down: the body axis is tilted in camera space and levelled here
    assert 5 < m["camera_pitch_deg"] < 30
    up = t.points["Neck"] - 0.5 * (t.points["LeftFoot"] + t.points["RightFoot"])
    assert np.degrees(np.arccos(np.median(up[:, 1] / np.linalg.norm(up, axis=1)))) < 6
    assert (t.points["Head"][:, 1] > t.points["Hips"][:, 1]).all()
    cl = clips.take_to_clips(t)
    assert len(cl) == 1 and cl[0].n_frames == 18
    jp = kinematics.forward_kinematics(cl[0].rotations, cl[0].root_position)
    assert (jp[:, sk.INDEX["Head"], 1] > jp[:, sk.INDEX["Hips"], 1] + 0.4).all()
    assert (jp[:, sk.INDEX["Hips"], 1] > jp[:, sk.INDEX["LeftFoot"], 1] + 0.6).all()


def test_camera_pitch_is_undone(real, tmp_path):
    """The same file seen by a camera pitched 7 degrees further down gives the same body."""
    base = next(ntu.read_takes(real))
    (body,), _ = ntu.group_bodies(ntu.read(real))
    th = np.radians(7.0)
    rx = np.array([[1, 0, 0], [0, np.cos(th), np.sin(th)], [0, -np.sin(th), np.cos(th)]])
    f = tmp_path / REAL
    f.write_text(ntu.format_skeleton(103, [ntu.KinectBody(body.body_id, body.frames, body.xyz @ rx.T, body.state)]))
    tilted = next(ntu.read_takes(f))
    assert tilted.provenance.meta["camera_pitch_deg"] == pytest.approx(
        base.provenance.meta["camera_pitch_deg"] + 7, abs=0.05
    )
    for name, v in base.points.items():
        np.testing.assert_allclose(tilted.points[name], v, atol=1e-3)  # per-axis median: 0.01 deg


def test_real_file_bone_directions(real):
    t = next(ntu.read_takes(real))
    err = np.concatenate(list(fidelity.bone_direction_errors(t).values()))
    assert np.median(err) < 10 and np.percentile(err, 90) < 20


def test_registered_by_extension(tmp_path):
    assert adapter_for(tmp_path / "x.skeleton").name == "ntu"


# ------------------------------------------------------------------------------- refusals
def test_missing_skeleton_list_is_refused(real, tmp_path):
    names = ntu.missing_skeletons()
    assert len(names) == 535 and "S001C002P005R002A008" in names and REAL[:-9] not in names
    listed = tmp_path / "S001C002P005R002A008.skeleton"
    listed.write_bytes(real.read_bytes())
    with pytest.raises(AdapterError, match="missing-skeleton") as e:
        list(ntu.read_takes(listed))
    assert str(listed) in str(e.value)


def _bad(tmp_path: Path, text: str, name: str = "S002C001P003R001A010.skeleton") -> str:
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(AdapterError) as e:
        list(ntu.read_takes(f))
    assert str(f) in str(e.value)
    return e.value.reason


def test_truncated_files(real, tmp_path):
    text = real.read_text()
    for frac in (0.001, 0.01, 0.2, 0.37, 0.5, 0.73, 0.9, 0.999):
        cut = int(len(text) * frac)
        _bad(tmp_path, text[:cut])
    line_end = text.rindex("\n", 0, len(text) // 2) + 1  # a clean cut at a line end
    assert "truncated" in _bad(tmp_path, text[:line_end])


def _edit(lines: list[str], k: int, new: str) -> str:
    out = list(lines)
    out[k] = new
    return "\n".join(out)


def test_malformed_files(real, tmp_path):
    text = real.read_text()
    lines = text.split("\n")
    assert "empty" in _bad(tmp_path, "")
    assert "no data" in _bad(tmp_path, "   \n\n")
    assert "no bodies" in _bad(tmp_path, "3\n0\n0\n0\n")
    assert "frame count" in _bad(tmp_path, "99999999999\n0\n")
    assert "frame count" in _bad(tmp_path, "abc\n0\n")
    j = 5  # a joint line of the first body
    tok = lines[j].split()
    assert "not a number" in _bad(tmp_path, _edit(lines, j, " ".join([tok[0], "abc"] + tok[2:])))
    assert "non-finite" in _bad(tmp_path, _edit(lines, j, " ".join(["nan"] + tok[1:])))
    assert "13 fields" in _bad(tmp_path, _edit(lines, j, lines[j] + " 7"))
    assert "trackingState" in _bad(tmp_path, _edit(lines, j, " ".join(tok[:-1] + ["5"])))
    assert "24 joints" in _bad(tmp_path, _edit(lines, 3, "24"))  # numJoints of the first body
    assert "joint lines" in _bad(tmp_path, "\n".join(lines[:4] + lines[5:]))  # one joint line missing
    assert "body count 7" in _bad(tmp_path, _edit(lines, 1, "7"))  # more than Kinect tracks
    assert "says 2 bodies" in _bad(tmp_path, _edit(lines, 1, "2"))  # one follows
    assert "not a number" in _bad(tmp_path, _edit(lines, 2, "7205759403793110x" + lines[2][17:]))
    assert "bodyID" in _bad(tmp_path, _edit(lines, 2, "-" + lines[2]))  # a number, not a tracking id
    assert "binary" in _bad(tmp_path, "1\n1\n\x00\x01garbage")


# ------------------------------------------------------------------------- synthetic bodies
def _kinect_track(motion: sc.SampleMotion, shift_x: float = 0.0, turn: bool = False) -> np.ndarray:
    """A sample motion as Kinect camera-space joints at 30 fps (the writer's own geometry)."""
    t = np.arange(0.0, motion.times[-1] + 1e-9, 1 / 30)
    pts = {n: np.stack([np.interp(t, motion.times, v[:, c]) for c in range(3)], 1) for n, v in motion.points().items()}
    side = {s: np.tile([0.0, 0.0, 1.0], (len(t), 1)) for s in ("Left", "Right")}
    world = ntu_samples.canonical_to_kinect(pts, side)
    if turn:  # face the other person
        world = world * np.array([-1.0, 1.0, -1.0])
    rot, off = ntu_samples.sample_camera_rotation()
    return world @ rot.T + off + np.array([shift_x, 0.0, 0.0])


@pytest.fixture(scope="module")
def wave():
    return next(m for m in sc.motions(0) if m.label == "wave")


def _write(tmp_path: Path, name: str, n_frames: int, bodies: list[ntu.KinectBody]) -> Path:
    f = tmp_path / name
    f.write_text(ntu.format_skeleton(n_frames, bodies))
    return f


def test_two_people_share_group(wave, tmp_path):
    a, b = _kinect_track(wave, -0.6), _kinect_track(wave, 0.6, turn=True)
    n = len(a)
    bodies = [
        ntu.KinectBody("72057594037931101", np.arange(n), a),
        ntu.KinectBody("72057594037931102", np.arange(n), b),
    ]
    f = _write(tmp_path, "S005C002P010R001A058.skeleton", n, bodies)  # A058 handshaking: mutual
    takes = list(ntu.read_takes(f))
    assert [t.provenance.track for t in takes] == [0, 1]
    assert {t.provenance.group_id for t in takes} == {f.stem}
    assert {t.provenance.meta["actor"] for t in takes} == {1, 2}
    assert {t.provenance.meta["body_id"] for t in takes} == {"72057594037931101", "72057594037931102"}
    assert all(t.provenance.label == "handshaking" and "mutual" in t.provenance.tags for t in takes)
    for t in takes:
        assert clips.take_to_clips(t)
    solo = _write(tmp_path, "S005C002P010R001A023.skeleton", n, bodies)  # hand waving: no group
    assert {t.provenance.group_id for t in ntu.read_takes(solo)} == {None}


def test_ghost_bodies_are_dropped_with_their_rule(wave, tmp_path):
    a = _kinect_track(wave)
    n = len(a)
    real = ntu.KinectBody("100", np.arange(n), a)
    short = ntu.KinectBody("200", np.arange(40, 48), a[40:48] + [1.0, 0.0, 0.0])  # 8 frames
    flat = a[:, :, :].copy()
    flat[..., 0], flat[..., 1] = a[..., 1] * 1.5, 0.2 + 0.1 * a[..., 0]  # a table: wide, low
    table = ntu.KinectBody("300", np.arange(n), flat + [1.5, 0.0, 0.0])
    f = _write(tmp_path, "S003C001P002R002A023.skeleton", n, [real, short, table])
    takes = list(ntu.read_takes(f))
    assert len(takes) == 1 and takes[0].provenance.meta["body_id"] == "100"
    w = " | ".join(takes[0].warnings)
    assert "body 200" in w and "length rule" in w
    assert "body 300" in w and "spread rule" in w
    assert {(d["body_id"], d["rule"]) for d in takes[0].provenance.meta["dropped_bodies"]} == {
        ("200", "length"),
        ("300", "spread"),
    }
    # a third real-looking person overlapping both actors is dropped by the motion ranking
    k = int(np.argmin(np.ptp(a[..., 0], 1) / np.ptp(a[..., 1], 1)))  # its most upright frame
    hips = a[k, ntu.K["SpineBase"]]
    still = np.broadcast_to(hips + 0.7 * (a[k] - hips), a.shape)  # small, motionless: least motion
    third = [
        ntu.KinectBody("400", np.arange(n), a + [0.8, 0, 0]),
        ntu.KinectBody("500", np.arange(n), still + [-0.8, 0, 0]),
    ]
    f = _write(tmp_path, "S003C001P002R002A058.skeleton", n, [real] + third)
    takes = list(ntu.read_takes(f))
    assert len(takes) == 2 and "body 500" in takes[0].warnings[0] and "motion-rank" in takes[0].warnings[0]
    # every body noise: refused, naming the rule
    f = _write(
        tmp_path,
        "S003C001P002R002A001.skeleton",
        50,
        [ntu.KinectBody("1", np.arange(5), a[:5]), ntu.KinectBody("2", np.arange(20, 30), a[:10])],
    )
    with pytest.raises(AdapterError, match="length rule"):
        list(ntu.read_takes(f))


def test_gaps_tracking_state_and_cuts(wave, tmp_path):
    a = _kinect_track(wave)[:180]
    keep = np.ones(180, bool)
    keep[50:60] = False  # 1/3 s absent: bridged by the shared gap filler
    keep[100:130] = False  # 1 s absent: the take is cut
    state = np.full((180, 25), 2)
    state[:, ntu.K["ElbowLeft"]] = 1
    state[150:154, ntu.K["KneeRight"]] = 0
    frames = np.flatnonzero(keep)
    f = _write(tmp_path, "S010C003P041R002A023.skeleton", 180, [ntu.KinectBody("9", frames, a[keep], state[keep])])
    takes = list(ntu.read_takes(f))
    assert [t.provenance.track for t in takes] == [0, 1]
    assert [(t.provenance.meta["start_frame"], t.provenance.meta["end_frame"]) for t in takes] == [(0, 99), (130, 179)]
    assert takes[1].times[0] == pytest.approx(130 / 30)
    assert np.isnan(takes[0].points["Hips"][50:60]).all() and np.isfinite(takes[0].points["Hips"][60:]).all()
    assert np.isnan(takes[1].points["RightLeg"][20:24]).all()  # not tracked -> NaN
    assert takes[1].provenance.meta["not_tracked_joints"] == 4
    assert takes[0].provenance.meta["inferred_fraction"] == pytest.approx(1 / 25)
    assert takes[0].provenance.meta["inferred_fraction_by_point"]["LeftForeArm"] == 1.0
    assert takes[0].provenance.meta["xsub_split"] == "test"
    for t in takes:
        c = clips.take_to_clips(t)
        assert c and all(np.isfinite(x.rotations).all() for x in c)


# ------------------------------------------------------------------------------ sample corpus
def _yaw_aligned(v: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """v rotated about Y by the angle that best matches ref (the clip is normalised in yaw)."""
    th = np.arctan2(
        np.sum(v[..., 2] * ref[..., 0] - v[..., 0] * ref[..., 2]),
        np.sum(v[..., 0] * ref[..., 0] + v[..., 2] * ref[..., 2]),
    )
    c, s = np.cos(th), np.sin(th)
    return v @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]).T


def _pitch(v: np.ndarray) -> float:
    return float(np.degrees(np.arctan2(-v[2], v[1])))


def test_sample_round_trip(tmp_path):
    written = 0
    bones = [(sk.INDEX[b.parent], sk.INDEX[b.child]) for b in sk.LIMB_BONES] + [(0, 1), (2, 3)]
    medians = []
    for m in sc.motions(0):
        files = ntu_samples.write_sample(m, tmp_path)
        if m.label not in ntu_samples.SAMPLE_CLASSES:
            assert files == []
            continue
        written += 1
        assert files[0].stem == ntu_samples.sample_name(m)
        takes = list(ntu.read_takes(files[0]))
        assert len(takes) == 1 and takes[0].provenance.dataset == "animgan-sample"
        assert takes[0].provenance.label == ntu.ACTIONS[ntu_samples.SAMPLE_CLASSES[m.label] - 1]
        cl = clips.take_to_clips(takes[0])
        jp = np.concatenate([kinematics.forward_kinematics(c.rotations, c.root_position) for c in cl])
        src = np.stack([m.points()[n] for n in sk.JOINTS], axis=1)
        _, ref = resample.resample(src, m.times, m.fps)
        n = min(len(ref), len(jp))
        vs = np.stack([ref[:n, c] - ref[:n, p] for p, c in bones], 1)
        vc = _yaw_aligned(np.stack([jp[:n, c] - jp[:n, p] for p, c in bones], 1), vs)
        cos = np.sum(vs * vc, -1) / np.linalg.norm(vs, axis=-1) / np.linalg.norm(vc, axis=-1)
        err = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        # The camera pitch is recovered up to the sample's own forward lean in its standing
        # frames (its per-joint jitter tilts it by a few degrees), which no body-based estimate
        # can tell from a pitch: compare the estimate with 10 degrees plus that lean.
        own = ntu_samples.canonical_to_kinect(
            {k: v for k, v in m.points().items()},
            {s: np.tile([0.0, 0.0, 1.0], (len(m.times), 1)) for s in ("Left", "Right")},
        )
        lean = _pitch(ntu.estimate_up([ntu.Body("0", np.arange(len(own)), own, np.full(own.shape[:2], 2), 0)])[0])
        assert takes[0].provenance.meta["camera_pitch_deg"] == pytest.approx(
            ntu_samples.SAMPLE_CAMERA[1] - lean, abs=0.5
        )
        assert np.median(err) < 4.5 and np.percentile(err, 90) < 6
        medians.append(np.median(err))
    assert written == 9
    assert np.mean(medians) < 3


def test_build_real_and_sample(shared_data, sample_corpus, tmp_path, capsys):
    out = tmp_path / "real"
    assert cli(["build", str(shared_data / "ntu"), "-o", str(out), "--quiet", "--workers", "1"]) == 0
    assert cli(["validate", "--fk", str(out)]) == 0
    manifest = json.loads((mf.snapshot(out) / "manifest.json").read_text())
    assert manifest["totals"]["clips"] >= 1 and manifest["totals"]["failed"] == 0
    out = tmp_path / "sample"
    assert cli(["build", str(sample_corpus / "ntu"), "-o", str(out), "--quiet", "--workers", "1"]) == 0
    assert cli(["validate", "--fk", str(out)]) == 0
    manifest = json.loads((mf.snapshot(out) / "manifest.json").read_text())
    assert manifest["totals"]["failed"] == 0 and manifest["totals"]["inputs"] == 9
