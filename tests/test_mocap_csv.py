"""Mocap CSV / C3D adapters: OptiTrack Motive, Vicon Nexus CSV, C3D, generic joint CSV.

Over 400 lines: the four dialects' tests share the helpers at the top (sample motions, bone
direction errors, the refusal check) and compare the dialects on the same trial."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from animgan.adapters import AdapterError, adapter_for, c3d_file, joint_csv, optitrack, vicon
from animgan.adapters import markersets as ms
from animgan.ops import clips as clipops
from animgan.ops import fidelity
from animgan.pipeline.sample_corpus import SampleMotion, make_motion
from animgan.pipeline.samples import joint_csv as joint_csv_samples
from animgan.pipeline.samples import optitrack as optitrack_samples
from animgan.pipeline.samples import vicon as vicon_samples

ACTIONS = ("walk", "run", "wave", "jump", "squat", "turn")


def _motion(action: str, fps: float, seconds: float = 3.0, take: str = "_00", seed: int = 1) -> SampleMotion:
    rot, root = make_motion(action, "neutral", fps, seconds, np.random.default_rng(seed))
    return SampleMotion(
        name=f"{action}_neutral{take}",
        label=action,
        style="neutral",
        subject="s01",
        fps=fps,
        rotations=rot,
        root_position=root,
    )


def _direction_errors(take, motion: SampleMotion) -> np.ndarray:
    """Degrees between the take's limb bones and the generating motion's, frame by frame."""
    src = motion.points()
    out = []
    for a, b in fidelity.BONES[:8]:
        s = np.stack([np.interp(take.times, motion.times, src[b][:, k] - src[a][:, k]) for k in range(3)], 1)
        c = take.points[b] - take.points[a]
        cos = np.sum(s * c, 1) / (np.linalg.norm(s, axis=1) * np.linalg.norm(c, axis=1))
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.concatenate(out)


def _fidelity(take) -> np.ndarray:
    take.points = {k: clipops.fill_gaps(v, take.times) for k, v in take.points.items()}
    return np.concatenate(list(fidelity.bone_direction_errors(take).values()))


def _one(path: Path):
    a = adapter_for(path)
    assert a is not None, path
    takes = list(a.read(path))
    assert len(takes) == 1
    return a.name, takes[0]


# ------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("action,fps", [("walk", 120.0), ("wave", 100.0), ("squat", 60.0)])
def test_motive_round_trip(tmp_path, action, fps):
    m = _motion(action, fps)
    files = optitrack_samples.write_sample(m, tmp_path)
    name, take = _one(files[0])
    assert name == "optitrack"
    assert take.source_fps == fps and len(take.times) == len(m.times)
    assert take.provenance.label == action and take.provenance.meta["up_axis"] == "y"
    # bone positions are joint positions: exact up to the file's 6 decimals
    for joint in ("Hips", "LeftHand", "RightFoot", "Head"):
        assert np.abs(take.points[joint] - m.points()[joint]).max() < 2e-5
    assert np.median(_direction_errors(take, m)) < 0.01
    assert np.median(_fidelity(take)) < 3.0


def test_motive_variants_units_layout_euler(tmp_path):
    m = _motion("run", 120.0)
    for units, parent, rtype in (("Meters", False, "Quaternion"), ("Centimeters", True, "XYZ")):
        p = tmp_path / f"run_{units}.csv"
        p.write_text(optitrack_samples.format_motive(m, units=units, with_parent=parent, rotation_type=rtype))
        (take,) = optitrack.read_takes(p)
        assert np.abs(take.points["LeftFoot"] - m.points()["LeftFoot"]).max() < 1e-4
        assert ("HeadFront" in take.points) == (rtype == "Quaternion")
        assert bool(take.warnings) == (rtype != "Quaternion")


def test_motive_orientation_points_follow_the_head(tmp_path):
    m = _motion("turn", 60.0)
    p = tmp_path / "turn.csv"
    p.write_text(optitrack_samples.format_motive(m))
    (take,) = optitrack.read_takes(p)
    from animgan.ops import kinematics

    g = kinematics.global_rotations(m.rotations)
    face = g[:, 4] @ np.array([0.0, 0.0, 1.0])  # the head's forward
    got = take.points["HeadFront"] - take.points["Head"]
    cos = np.sum(face * got, 1) / np.linalg.norm(got, axis=1)
    assert cos.min() > 0.9999


@pytest.mark.parametrize("fmt", ["csv", "c3d"])
@pytest.mark.parametrize("action", ["walk", "jump", "turn"])
def test_plug_in_gait_round_trip(tmp_path, fmt, action):
    m = _motion(action, 100.0, take="_01")
    labels, xyz, rate = vicon_samples.sample_markers(m)
    path = tmp_path / f"{action}.{fmt}"
    if fmt == "csv":
        path.write_text(vicon_samples.format_nexus_csv(labels, xyz, rate))
    else:
        vicon_samples.write_c3d(path, labels, xyz, rate, vicon_samples.sample_measurements())
    name, take = _one(path)
    assert name == ("vicon" if fmt == "csv" else "c3d")
    assert take.provenance.meta["up_axis"] == "z"  # detected: the lab is Z up
    src = m.points()
    ok = np.isfinite(take.points["Chest"]).all(axis=1)
    assert ok.sum() >= len(ok) - 4  # the written 4-frame occlusion (CSV)
    for joint in ("Hips", "LeftUpLeg", "RightLeg", "LeftFoot", "RightArm", "LeftHand", "Neck", "Head"):
        err = np.linalg.norm(take.points[joint][ok] - src[joint][ok], axis=1)
        assert err.max() < 2e-3, joint  # joint centres back to 2 mm
    elbow = np.linalg.norm(take.points["LeftForeArm"][ok] - src["LeftForeArm"][ok], axis=1)
    assert elbow.max() < 0.015  # 11 mm: jitter-bent straight arms
    d = _direction_errors(take, m)
    assert np.nanmedian(d) < 1.0 and np.nanpercentile(d, 95) < 3.0
    assert np.median(_fidelity(take)) < 4.0


def test_c3d_uses_processing_widths(tmp_path):
    m = _motion("walk", 100.0, take="_01")
    labels, xyz, rate = vicon_samples.sample_markers(m)
    wide = vicon_samples.sample_measurements()
    wide.knee_width = {"L": 0.16, "R": 0.16}  # a wrong width moves the knee centre
    a, b = tmp_path / "a.c3d", tmp_path / "b.c3d"
    vicon_samples.write_c3d(a, labels, xyz, rate, vicon_samples.sample_measurements())
    vicon_samples.write_c3d(b, labels, xyz, rate, wide)
    (ta,), (tb,) = vicon.read_takes_c3d(a), vicon.read_takes_c3d(b)
    src = m.points()["LeftLeg"]
    ea = np.linalg.norm(ta.points["LeftLeg"] - src, axis=1).max()
    eb = np.linalg.norm(tb.points["LeftLeg"] - src, axis=1).max()
    assert ea < 1e-3 < 0.02 < eb


def test_up_option_overrides_detection(tmp_path):
    m = _motion("walk", 100.0, take="_01")
    labels, xyz, rate = vicon_samples.sample_markers(m)
    p = tmp_path / "w.csv"
    p.write_text(vicon_samples.format_nexus_csv(labels, xyz, rate, gaps=False))
    (auto,) = vicon.read_takes_csv(p)
    (z,) = vicon.read_takes_csv(p, up="z")
    (y,) = vicon.read_takes_csv(p, up="y")
    assert np.allclose(auto.points["Head"], z.points["Head"])
    assert y.provenance.meta["up_axis"] == "y"
    assert not np.allclose(auto.points["Head"], y.points["Head"])


@pytest.mark.parametrize("action", ["jump", "walk"])  # jump: mm, Z up, frame + fps, marker line;
def test_joint_csv_round_trip(tmp_path, action):  # walk: cm, Y up, time column, ".X" spelling
    m = _motion(action, 30.0, take="_02")
    files = joint_csv_samples.write_sample(m, tmp_path)
    name, take = _one(files[0])
    assert name == "joint_csv"
    assert np.abs(take.points["LeftForeArm"] - m.points()["LeftForeArm"]).max() < 1e-4
    assert np.allclose(take.times, m.times, atol=1e-5)
    assert take.provenance.label == action
    assert np.median(_fidelity(take)) < 3.0


def test_joint_csv_folder_mapping_and_shared_table(tmp_path):
    m = _motion("squat", 30.0, take="_02")
    text = joint_csv_samples.format_joint_csv(
        m, joint_csv_samples.SAMPLE_NAMES, 1000.0, "z", marker=False, time_column=True
    )
    (tmp_path / "take.csv").write_text(text)
    (tmp_path / "names.json").write_text(json.dumps(joint_csv_samples.SAMPLE_NAMES))
    assert adapter_for(tmp_path / "take.csv") is None  # no marker line, no mapping yet
    (tmp_path / "joints.json").write_text(json.dumps({"units": "mm", "up": "z", "joints": "names.json"}))
    name, take = _one(tmp_path / "take.csv")
    assert name == "joint_csv"
    assert np.abs(take.points["Head"] - m.points()["Head"]).max() < 1e-4


def test_joint_csv_unit_and_up_detection_without_mapping(tmp_path):
    m = _motion("walk", 30.0)
    names = {bp: bp for bp in joint_csv_samples.SAMPLE_NAMES}
    p = tmp_path / "plain.csv"
    p.write_text(joint_csv_samples.format_joint_csv(m, names, 100.0, "z", marker=True, time_column=True))
    (take,) = joint_csv.read_takes(p)
    assert take.provenance.meta["unit"] == "cm" and take.provenance.meta["up_axis"] == "z"
    assert np.abs(take.points["LeftFoot"] - m.points()["LeftFoot"]).max() < 1e-4


# --------------------------------------------------------------------------------- refusals
def _motive_text(tmp_path) -> str:
    return optitrack_samples.format_motive(_motion("walk", 60.0, seconds=1.0))


def _refused(path: Path, *words: str, **options) -> str:
    a = adapter_for(path)
    assert a is not None
    with pytest.raises(AdapterError) as e:
        list(a.read(path, **options))
    assert e.value.path == str(path)
    for w in words:
        assert w in e.value.reason, e.value.reason
    return e.value.reason


def test_malformed_csv_cells(tmp_path):
    text = _motive_text(tmp_path)
    lines = text.splitlines()
    ragged = tmp_path / "ragged.csv"
    ragged.write_text("\n".join(lines[:12] + [",".join(lines[12].split(",")[:30])] + lines[13:]) + "\n")
    _refused(ragged, "ragged row", "file line 13")
    word = tmp_path / "word.csv"
    cells = lines[10].split(",")
    cells[7] = "abc"
    word.write_text("\n".join(lines[:10] + [",".join(cells)] + lines[11:]) + "\n")
    _refused(word, "non-numeric", "'abc'", "file line 11")
    inf = tmp_path / "inf.csv"
    cells[7] = "inf"
    inf.write_text("\n".join(lines[:10] + [",".join(cells)] + lines[11:]) + "\n")
    _refused(inf, "infinite")
    huge = tmp_path / "huge.csv"
    cells[7] = "1e12"
    huge.write_text("\n".join(lines[:10] + [",".join(cells)] + lines[11:]) + "\n")
    _refused(huge, "from the origin")


def test_gaps_become_nan_and_are_bridged(tmp_path):
    text = _motive_text(tmp_path)
    lines = text.splitlines()
    out = []
    for i, line in enumerate(lines):
        cells = line.split(",")
        if 20 <= i < 24:  # a short dropout of the left hand's position
            j = 2 + 8 * 7 + 4  # bone 8 (LeftHand): 4 rotation + 3 position columns
            cells[j : j + 3] = ["", "", ""]
        out.append(",".join(cells))
    p = tmp_path / "gaps.csv"
    p.write_text("\n".join(out) + "\n")
    (take,) = optitrack.read_takes(p)
    assert np.isnan(take.points["LeftHand"][12:16]).all()
    assert np.isfinite(take.points["LeftHand"][:12]).all()
    assert clipops.take_to_clips(take)


def test_motive_refusals(tmp_path):
    text = _motive_text(tmp_path)
    local = tmp_path / "local.csv"
    local.write_text(text.replace("Coordinate Space,Global", "Coordinate Space,Local", 1))
    _refused(local, "Local")
    rigid = tmp_path / "rigid.csv"
    lines = text.splitlines()
    lines[2] = lines[2].replace("Bone", "Rigid Body")
    lines[3] = lines[3].replace("Skel:", "Prop")
    rigid.write_text("\n".join(lines) + "\n")
    _refused(rigid, "no body to convert", "only rigid bodies")
    headless = tmp_path / "headless.csv"
    headless.write_text("\n".join(text.splitlines()[:5]) + "\n")
    _refused(headless, "Frame")


def test_motive_marker_exports(tmp_path):
    """Markers only: refused unless they are a full-body Plug-in Gait set (then converted)."""
    m = _motion("walk", 100.0)
    labels, xyz, rate = vicon_samples.sample_markers(m)
    xyz = xyz @ ms.up_rotation("z").T  # back to Motive's Y up

    def motive_markers(names):
        T = len(xyz)
        head = (
            f"Format Version,1.23,Take Name,x,Export Frame Rate,{rate:g},Rotation Type,Quaternion,"
            "Length Units,Millimeters,Coordinate Space,Global"
        )
        rows = [
            head,
            "",
            ",Type," + ",".join("Marker,Marker,Marker" for _ in names),
            ",Name," + ",".join(f"{n},{n},{n}" for n in names),
            ",ID," + ",".join("1,1,1" for _ in names),
            ",," + ",".join("Position,Position,Position" for _ in names),
            "Frame,Time (Seconds)," + ",".join("X,Y,Z" for _ in names),
        ]
        body = np.concatenate([np.arange(T)[:, None], (np.arange(T) / rate)[:, None], xyz.reshape(T, -1)], 1)
        return "\n".join(rows + [",".join(f"{v:.4f}" for v in r) for r in body]) + "\n"

    pig = tmp_path / "pig.csv"
    pig.write_text(motive_markers(labels))
    (take,) = optitrack.read_takes(pig)
    assert take.provenance.meta["kind"] == "plug-in-gait markers" and take.provenance.meta["up_axis"] == "y"
    assert np.linalg.norm(take.points["LeftUpLeg"] - m.points()["LeftUpLeg"], axis=1).max() < 2e-3
    other = tmp_path / "other.csv"
    other.write_text(motive_markers([f"Skel:Marker{i}" for i in range(len(labels))]))
    _refused(other, "marker-only export", "Plug-in Gait")


def test_c3d_refusals(tmp_path):
    m = _motion("walk", 100.0, seconds=2.0, take="_01")
    labels, xyz, rate = vicon_samples.sample_markers(m)
    good = tmp_path / "good.c3d"
    vicon_samples.write_c3d(good, labels, xyz, rate, None)
    data = good.read_bytes()
    trunc = tmp_path / "trunc.c3d"
    trunc.write_bytes(data[: len(data) // 2])
    _refused(trunc, "truncated")
    garbage = tmp_path / "garbage.c3d"
    garbage.write_bytes(b"\x02\x50" + bytes(range(256)) * 8)
    _refused(garbage, "C3D")
    big = bytearray(data)
    big[6:10] = (1).to_bytes(2, "little") + (65535).to_bytes(2, "little")  # frames 1..65535
    big[2:4] = (60000).to_bytes(2, "little")  # 60000 points
    huge = tmp_path / "huge.c3d"
    huge.write_bytes(bytes(big))
    _refused(huge, "limit")
    not_c3d = tmp_path / "text.c3d"
    not_c3d.write_text("hello")
    assert adapter_for(not_c3d) is None


def test_joint_csv_refusals(tmp_path):
    m = _motion("walk", 30.0, seconds=1.0, take="_02")
    joint_csv_samples.write_sample(m, tmp_path)
    csv_path = tmp_path / "walk_neutral_02_joints.csv"
    mapping = tmp_path / "walk_neutral_02_joints.mapping.json"
    base = json.loads(mapping.read_text())
    mapping.write_text(json.dumps({**base, "joints": "../outside.json"}))
    _refused(csv_path, "outside the file's folder")
    mapping.write_text(json.dumps({**base, "joints": {**base["joints"], "Tail": "tail"}}))
    _refused(csv_path, "unknown body points", "Tail")
    mapping.write_text(json.dumps({**base, "joints": {"Hips": "pelvis"}}))
    _refused(csv_path, "no x/y/z columns", "LeftFoot")
    mapping.write_text("{not json")
    _refused(csv_path, "mapping")
    mapping.write_text(json.dumps({**base, "units": "furlongs"}))
    _refused(csv_path, "unknown length unit")


def test_sniffers_are_strict(tmp_path, shared_data):
    text = _motive_text(tmp_path)
    (tmp_path / "m.csv").write_text(text)
    assert adapter_for(tmp_path / "m.csv").name == "optitrack"
    (tmp_path / "table.csv").write_text("Subject,Trial #,Motion Description\n1,1,walk\n")
    assert adapter_for(tmp_path / "table.csv") is None
    (tmp_path / "xyz.csv").write_text("frame,a_x,a_y,a_z,b_x,b_y,b_z,c_x,c_y,c_z\n0,1,2,3,4,5,6,7,8,9\n")
    assert adapter_for(tmp_path / "xyz.csv") is None  # joint-like, but no mapping
    for f in (shared_data / "bvh").glob("*.csv"):
        a = adapter_for(f)
        assert a is None or a.name not in ("optitrack", "vicon", "joint_csv"), f


# --------------------------------------------------------------------------------- real files
def test_real_motive_skeleton(shared_data):
    p = shared_data / "csv" / "optitrack_motive_gaga_example.csv"
    name, take = _one(p)
    assert name == "optitrack"
    meta = take.provenance.meta
    assert meta["asset"] == "763" and meta["up_axis"] == "y" and meta["unit_scale"] == 0.001
    assert take.source_fps == 120.0 and len(take.times) == 32
    assert meta["bones"]["Hips"] == "763:763" and meta["bones"]["LeftArm"] == "763:LUArm"
    height = take.points["Head"][:, 1] - take.points["LeftFoot"][:, 1]
    assert 1.2 < np.median(height) < 1.8  # metres, upright
    # head orientation agrees with the face direction the positions imply (within 45 degrees)
    fwd = take.points["HeadFront"] - take.points["Head"]
    lat = take.points["LeftArm"] - take.points["RightArm"]
    assert np.all(
        np.sum(np.cross(lat, [0, 1, 0]) * fwd, 1) / np.linalg.norm(lat, axis=1) / np.linalg.norm(fwd, axis=1) > 0.7
    )
    clips = clipops.take_to_clips(take)
    assert len(clips) == 1 and clips[0].n_frames == 2


@pytest.mark.parametrize("fname", ["pyomeca_vicon_nexus_markers.csv", "pyomeca_markers_analogs.c3d"])
def test_real_marker_files_are_refused_with_reason(shared_data, fname):
    p = shared_data / "csv" / fname
    _refused(p, "not a full-body Plug-in Gait set", "Daphnee", "left leg (all:", "head (all:")


def test_real_c3d_and_csv_hold_the_same_trial(shared_data):
    labels_c, xyz_c, rate_c, unit_c, _ = c3d_file.read_c3d(shared_data / "csv" / "pyomeca_markers_analogs.c3d")
    labels_v, xyz_v, rate_v, unit_v, frames = vicon.read_nexus_csv(
        shared_data / "csv" / "pyomeca_vicon_nexus_markers.csv"
    )
    assert labels_c == labels_v and rate_c == rate_v == 100.0 and unit_c == unit_v == "mm"
    assert xyz_c.shape == xyz_v.shape == (580, 51, 3)
    both = np.isfinite(xyz_c) & np.isfinite(xyz_v)
    assert np.abs(xyz_c[both] - xyz_v[both]).max() < 0.01


def test_build_real_and_sample_files(tmp_path, shared_data):
    from animgan.pipeline.build import build
    from animgan.pipeline.ingest import Settings
    from animgan.schemas import manifest as mf
    from animgan.schemas.shards import validate_table

    src = tmp_path / "src"
    src.mkdir()
    for mod, take in ((optitrack_samples, "_00"), (vicon_samples, "_01"), (joint_csv_samples, "_02")):
        for action in ("walk", "jump"):
            mod.write_sample(_motion(action, 60.0, seconds=2.0, take=take), src)
    out = tmp_path / "out"
    m = build([src, shared_data / "csv"], out, Settings(), workers=1, progress=False)
    by = {Path(i["path"]).name: i for i in m["inputs"]}
    assert by["optitrack_motive_gaga_example.csv"]["status"] == "ok"
    for f in ("pyomeca_vicon_nexus_markers.csv", "pyomeca_markers_analogs.c3d"):
        assert by[f]["status"] == "failed" and "Plug-in Gait" in by[f]["error"]
    sample = [i for n, i in by.items() if not n.startswith(("optitrack_", "pyomeca_")) and n.endswith((".csv", ".c3d"))]
    assert len(sample) == 6 and all(i["status"] == "ok" for i in sample)
    assert {i["adapter"] for i in sample} == {"optitrack", "joint_csv", "vicon", "c3d"}
    assert validate_table(mf.read_table(out)) == []
    report = json.loads((mf.snapshot(out) / "report.json").read_text())
    assert len(report["failures"]) == 2


def test_sample_writers_stay_small(tmp_path):
    from animgan.pipeline.sample_corpus import motions

    for mod in (optitrack_samples, vicon_samples, joint_csv_samples):
        folder = tmp_path / mod.__name__.rsplit(".", 1)[-1]
        folder.mkdir()
        data = [f for m in motions(0) for f in mod.write_sample(m, folder) if f.suffix in (".csv", ".c3d")]
        assert 3 <= len(data) <= 20


def test_motive_two_skeletons_give_two_tracks(tmp_path):
    a, b = _motion("walk", 60.0, seconds=1.5), _motion("wave", 60.0, seconds=1.5, seed=2)
    ta = optitrack_samples.format_motive(a, skeleton="Alice").splitlines()
    tb = optitrack_samples.format_motive(b, skeleton="Bob").splitlines()
    merged = ta[:2] + [x + "," + y.split(",", 2)[2] for x, y in zip(ta[2:], tb[2:])]
    p = tmp_path / "pair.csv"
    p.write_text("\n".join(merged) + "\n")
    takes = list(optitrack.read_takes(p))
    assert [t.provenance.meta["asset"] for t in takes] == ["Alice", "Bob"]
    assert [t.provenance.track for t in takes] == [0, 1]
    assert takes[0].provenance.group_id and takes[0].provenance.group_id == takes[1].provenance.group_id
    assert np.abs(takes[1].points["RightHand"] - b.points()["RightHand"]).max() < 2e-5
