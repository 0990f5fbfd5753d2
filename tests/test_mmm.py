"""KIT-ML / MMM adapter: model facts, conventions on the real motion, both layouts, sidecars,
malformed and hostile input, the writer's round trip, and the build over the shared KIT folder."""

from __future__ import annotations

import copy
import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import interp1d
from scipy.spatial.transform import Rotation

from animgan.adapters import mmm
from animgan.adapters.base import AdapterError, adapter_for
from animgan.core import skeleton as sk
from animgan.ops import clips, fidelity, kinematics, mmm_kinematics, retarget
from animgan.pipeline.sample_corpus import motions
from animgan.pipeline.samples import mmm as mmm_samples
from animgan.schemas import manifest as mf


@pytest.fixture(scope="module")
def kit(shared_data) -> Path:
    return shared_data / "kit"


@pytest.fixture(scope="module")
def real(kit) -> Path:
    return kit / "00001_mmm.xml"


@pytest.fixture(scope="module")
def real_take(real):
    return next(mmm.read_takes(real))


def _limb_angles(a: dict, b: dict) -> np.ndarray:
    out = []
    for bone in sk.LIMB_BONES:
        u, v = a[bone.child] - a[bone.parent], b[bone.child] - b[bone.parent]
        cos = np.sum(u * v, 1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.concatenate(out)


# ------------------------------------------------------------------------------ model facts
def test_model_json_regenerates_from_the_reference_xml(kit):
    built = mmm.build_model(kit / "mmm_reference_model.xml")
    stored = json.loads(mmm.MODEL_JSON.read_text())
    assert built == stored
    assert mmm.model_json_text(built) == mmm.MODEL_JSON.read_text()


def test_model_is_a_1m_winter_body_with_chain_order_from_child_links():
    d = json.loads(mmm.MODEL_JSON.read_text())
    assert d["reference_height_m"] == pytest.approx(1.0, abs=1e-6)
    f = d["height_fractions"]  # Winter (2009): hip joint 0.530 H, shoulder 0.818 H, chin 0.870 H
    assert f["LeftUpLeg"] == pytest.approx(0.530, abs=1e-3)
    assert f["LeftArm"] == pytest.approx(0.818, abs=1e-3) and f["Neck"] == pytest.approx(0.818, abs=1e-3)
    assert f["Head"] == pytest.approx(0.870, abs=1e-3)
    plan = mmm_samples.ik_plan()
    assert plan["LeftArm"]["dofs"] == ["LSx_joint", "LSz_joint", "LSy_joint"]  # not x, y, z
    assert plan["LeftFoot"]["dofs"] == ["LAx_joint", "LAz_joint", "LAy_joint"]
    assert plan["LeftForeArm"]["dofs"] == ["LEx_joint", "LEz_joint"]
    assert plan["RightLeg"]["dofs"] == ["RKx_joint"]
    # zero pose: the ankle hangs 491 H/1000 below the hip joint, 52 H/1000 to the left (-x)
    model = mmm.load_model()
    pos, _ = mmm.forward_kinematics(model, {}, np.zeros((1, 3)), np.zeros((1, 3)), 1.8)
    ankle = pos[0, model.index["LAsegment_joint"]]
    assert ankle == pytest.approx([-0.052 * 1.8, 0.0, -0.491 * 1.8], abs=1e-9)


# ------------------------------------------------------------------ conventions, real motion
def test_real_walk_is_upright_on_the_floor_and_walks_forward(real_take):
    t = real_take
    assert len(t.times) == 378 and t.source_fps == pytest.approx(100.0)
    assert t.times[0] == 0.0 and t.times[-1] == pytest.approx(3.77)
    p = t.points
    assert set(retarget.REQUIRED) <= set(p)
    assert np.all(p["Head"][:, 1] - p["Hips"][:, 1] > 0.4)
    assert np.all(p["HeadTop"][:, 1] > p["Head"][:, 1])
    low = np.minimum(p["LeftFoot"][:, 1], p["RightFoot"][:, 1])
    assert low.max() - low.min() < 0.05  # one ankle always near the floor
    assert 0.05 < low.min() < 0.15  # the ankle joint, ~0.04 H above the sole
    assert np.median(p["HeadTop"][:, 1] - low) == pytest.approx(1.82 - 0.039 * 1.82, abs=0.08)
    # walks the way it faces: travel along the body's forward (hips -> left hip x up)
    lat = p["LeftUpLeg"] - p["RightUpLeg"]
    fwd = np.cross(lat, [0.0, 1.0, 0.0])
    move = p["Hips"][-1] - p["Hips"][150]
    assert np.linalg.norm(move[[0, 2]]) > 1.0
    assert np.dot(np.mean(fwd[150:], axis=0), move) > 0.9 * np.linalg.norm(np.mean(fwd[150:], axis=0)) * np.linalg.norm(
        move
    )
    # alternate steps: each ankle leaves the floor, the left one first
    lift = {s: t.times[np.argmax(p[s + "Foot"][:, 1] > p[s + "Foot"][:, 1].min() + 0.03)] for s in ("Left", "Right")}
    assert 1.5 < lift["Left"] < lift["Right"] < 3.0
    assert t.provenance.dataset == "kit-ml" and t.provenance.subject == "4"
    assert t.provenance.meta["height_m"] == 1.82 and t.provenance.meta["layout"] == "1.x"


def test_root_rotation_is_rz_ry_rx(real, monkeypatch):
    """Standing still (first 1.7 s), both soles are level with R = Rz(yaw) Ry(pitch) Rx(roll),
    and 2 cm apart with the reverse order."""
    m = mmm.read(real)
    model = mmm.load_model()
    stand = slice(0, 170)
    q = {n: m.joint_positions[stand, k] for k, n in enumerate(m.joint_names)}

    def sole_gap():
        pos, _ = mmm.forward_kinematics(model, q, m.root_position_mm[stand] / 1000, m.root_rotation[stand], m.height_m)
        z = pos[:, [model.index[n] for n in mmm.SOLE_NODES], 2]
        return np.median(np.abs(z[:, 0] - z[:, 1]))

    assert sole_gap() < 0.003
    # forward_kinematics looks root_matrix up in its own module (ops), so patch it there
    monkeypatch.setattr(mmm_kinematics, "root_matrix", lambda rpy: Rotation.from_euler("XYZ", rpy).as_matrix())
    assert sole_gap() > 0.015  # Rx(roll) Ry(pitch) Rz(yaw)


def test_real_clip_is_upright_and_faithful(real_take):
    cs = clips.take_to_clips(real_take)
    assert len(cs) == 1 and cs[0].n_frames == 19
    c = cs[0]
    fk = kinematics.forward_kinematics(c.rotations, c.root_position, with_end_sites=True)
    assert np.all(fk[:, sk.INDEX["Head"], 1] > fk[:, sk.INDEX["Hips"], 1] + 0.3)
    lowest = fk[:, :, 1].min(axis=1)  # feet (toes): the clip stands on y = 0
    # (its planted feet flat on it, nothing sunk more than clips.MAX_DIG_M into it)
    assert -clips.MAX_DIG_M - 1e-6 < lowest.min() < 0.02 and np.all(lowest < 0.06)
    assert np.all(fk[:, list(sk.FOOT_JOINTS), 1].min(axis=1) < 0.1)
    assert c.root_position[-1, 2] - c.root_position[0, 2] > 1.0  # forward is +Z after normalising
    err = np.concatenate(list(fidelity.bone_direction_errors(real_take).values()))
    assert np.median(err) < 10.0 and np.percentile(err, 90) < 20.0


# -------------------------------------------------------------------------- MMM 2.x layout
def _to_v2(src: Path, dst: Path, split_at: int | None = None, kin_every: int = 1) -> None:
    """Rewrite a 1.x file in the Sensor-based 2.x layout (optionally two Kinematic sensors, or
    joint angles at every `kin_every`-th frame only)."""
    root = mmm.parse_xml(src)
    motion = root.find("Motion")
    names = [j.get("name") for j in motion.find("JointOrder")]
    new = ET.Element("MMM", version="2.0")
    m2 = ET.SubElement(new, "Motion", name=motion.get("name"), synchronized="true")
    model = ET.SubElement(m2, "Model", path="mmm.xml")
    model.append(copy.deepcopy(motion.find("ModelProcessorConfig")))
    sensors = ET.SubElement(new.find("Motion"), "Sensors")
    pose = ET.SubElement(sensors, "Sensor", type="ModelPose", version="1.0")
    ET.SubElement(pose, "Configuration")
    pm = ET.SubElement(pose, "Measurements")
    groups = [names] if split_at is None else [names[:split_at], names[split_at:]]
    kins = []
    for g in groups:
        s = ET.SubElement(sensors, "Sensor", type="Kinematic", version="1.0")
        cfg = ET.SubElement(s, "Configuration")
        for n in g:
            ET.SubElement(cfg, "Joint", name=n)
        kins.append(ET.SubElement(s, "Measurements"))
    for i, f in enumerate(motion.find("MotionFrames")):
        ts = f.findtext("Timestep").strip()
        meas = ET.SubElement(pm, "Measurement", timestep=ts)
        for tag in ("RootPosition", "RootRotation"):
            ET.SubElement(meas, tag).text = f.findtext(tag)
        if i % kin_every:
            continue
        vals = f.findtext("JointPosition").split()
        k = 0
        for g, km in zip(groups, kins):
            ET.SubElement(ET.SubElement(km, "Measurement", timestep=ts), "JointPosition").text = " ".join(
                vals[k : k + len(g)]
            )
            k += len(g)
    ET.ElementTree(new).write(dst, encoding="utf-8", xml_declaration=True)


@pytest.mark.parametrize("split_at", [None, 20])
def test_v2_layout_gives_the_same_clip(real, real_take, tmp_path, split_at):
    f = tmp_path / "00001_mmm.xml"
    _to_v2(real, f, split_at)
    take = next(mmm.read_takes(f))
    assert take.provenance.meta["layout"] == "2.x"
    np.testing.assert_allclose(take.times, real_take.times)
    for k, v in real_take.points.items():
        np.testing.assert_allclose(take.points[k], v, atol=1e-9)
    a, b = clips.take_to_clips(real_take)[0], clips.take_to_clips(take)[0]
    np.testing.assert_allclose(a.rotations, b.rotations, atol=1e-6)
    np.testing.assert_allclose(a.root_position, b.root_position, atol=1e-6)


def test_v2_unsynchronised_joint_sensor_is_interpolated(real, real_take, tmp_path):
    f = tmp_path / "00001_mmm.xml"
    _to_v2(real, f, kin_every=2)  # joints at 50 Hz, root at 100 Hz
    take = next(mmm.read_takes(f))
    assert len(take.times) == len(real_take.times)
    for k in ("LeftHand", "RightFoot", "Head"):
        assert np.abs(take.points[k] - real_take.points[k])[:-1].max() < 0.01


# -------------------------------------------------------------------------------- sidecars
def test_annotations_and_meta_sidecars(real, tmp_path):
    f = tmp_path / "00001_mmm.xml"
    shutil.copy(real, f)
    assert next(mmm.read_takes(f)).provenance.label is None
    (tmp_path / "00001_annotations.json").write_text(json.dumps(["A person walks forward.", "someone walks"]))
    meta = {"source": {"database": {"identifier": "kit", "motion_id": 1}}, "nb_annotations": 2}
    (tmp_path / "00001_meta.json").write_text(json.dumps(meta))
    p = next(mmm.read_takes(f)).provenance
    assert p.label == "A person walks forward." and p.text == ["A person walks forward.", "someone walks"]
    assert p.meta["kit_meta"] == meta and p.tags == []
    (tmp_path / "00001_annotations.json").write_text(json.dumps({"not": "a list"}))
    (tmp_path / "00001_meta.json").write_text("{broken")
    p = next(mmm.read_takes(f)).provenance
    assert p.label is None and "bad-annotations-json" in p.tags and "bad-meta-json" in p.tags


# ------------------------------------------------------------------------- malformed input
def _variant(real: Path, tmp_path: Path, name: str, edit) -> Path:
    text = real.read_text()
    f = tmp_path / name
    f.write_text(edit(text))
    return f


def _second_joint_position(text: str, fn) -> str:
    a = text.index("<JointPosition>", text.index("<JointPosition>") + 1) + len("<JointPosition>")
    b = text.index("</JointPosition>", a)
    return text[:a] + fn(text[a:b]) + text[b:]


@pytest.mark.parametrize(
    "case, edit, reason",
    [
        ("truncated", lambda t: t[: len(t) // 2], "malformed XML"),
        (
            "nojointorder",
            lambda t: t[: t.index("<JointOrder>")] + t[t.index("</JointOrder>") + 13 :],
            "no <JointOrder>",
        ),
        (
            "shortframe",
            lambda t: _second_joint_position(t, lambda s: s.split(None, 1)[1]),
            "frame 1: <JointPosition> has 43 values, expected 44",
        ),
        ("nan", lambda t: _second_joint_position(t, lambda s: "nan " + s.split(None, 1)[1]), "frame 1: non-finite"),
        ("word", lambda t: _second_joint_position(t, lambda s: "x1 " + s.split(None, 1)[1]), "frame 1: non-numeric"),
        (
            "badroot",
            lambda t: t.replace("<RootPosition>1142.89 -252.863 973.795", "<RootPosition>1142.89 -252.863", 1),
            "frame 1: <RootPosition> has 2 values",
        ),
        ("time", lambda t: t.replace("<Timestep>0.01</Timestep>", "<Timestep>0</Timestep>", 1), "does not increase"),
        ("notmmm", lambda t: t.replace("<MMM>", "<Robot>").replace("</MMM>", "</Robot>"), "expected <MMM>"),
        ("dupjoint", lambda t: t.replace("name='BLNy_joint'", "name='BLNx_joint'", 1), "repeats joints"),
    ],
)
def test_malformed_files_are_refused_with_the_file_named(real, tmp_path, case, edit, reason):
    f = _variant(real, tmp_path, f"{case}_mmm.xml", edit)
    with pytest.raises(AdapterError) as e:
        next(mmm.read_takes(f))
    assert str(f) in str(e.value) and reason in str(e.value)


def test_empty_file_is_refused(tmp_path):
    f = tmp_path / "empty_mmm.xml"
    f.write_bytes(b"")
    with pytest.raises(AdapterError, match="empty file"):
        next(mmm.read_takes(f))


BILLION_LAUGHS = b"""<?xml version="1.0"?>
<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
<!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
<!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">]>
<MMM><Motion name="&lol4;"/></MMM>"""
EXTERNAL = b"""<?xml version="1.0"?>
<!DOCTYPE MMM [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>
<MMM><Motion name="x">&xxe;</Motion></MMM>"""


@pytest.mark.parametrize("data", [BILLION_LAUGHS, EXTERNAL], ids=["billion-laughs", "external-entity"])
def test_entity_attacks_are_refused(tmp_path, data):
    f = tmp_path / "attack_mmm.xml"
    f.write_bytes(data)
    with pytest.raises(AdapterError, match="XML refused") as e:
        next(mmm.read_takes(f))
    assert str(f) in str(e.value)
    with pytest.raises(AdapterError, match="declares a DTD"):  # the byte scan on its own
        mmm.parse_xml_bytes(data, f, use_defused=False)
    # the second guard on its own: defusedxml refuses the same documents
    pytest.importorskip("defusedxml")
    with pytest.raises(AdapterError, match="XML refused: (DTDForbidden|EntitiesForbidden|ExternalReferenceForbidden)"):
        mmm.parse_xml_bytes(data, f, scan=False)
    # UTF-16 would hide the DTD from the byte scan: refused outright
    with pytest.raises(AdapterError, match="UTF-16"):
        mmm.parse_xml_bytes(data.decode().replace('"1.0"?>', '"1.0" encoding="utf-16"?>').encode("utf-16"), f)


def test_only_mmm_documents_are_claimed(kit, real, tmp_path):
    assert adapter_for(kit / "mmm_reference_model.xml") is None
    assert adapter_for(real).name == "mmm"
    other = tmp_path / "walk.xml"
    shutil.copy(real, other)
    assert adapter_for(other).name == "mmm"
    (tmp_path / "robot.xml").write_text("<?xml version='1.0'?>\n<Robot RootNode='a'/>")
    assert adapter_for(tmp_path / "robot.xml") is None


# ----------------------------------------------------------------------- writer round trip
@pytest.mark.parametrize("name", ["walk_tired_02", "wave_tired_02", "jump_tired_02", "turn_neutral_00"])
def test_write_sample_round_trip(tmp_path, name):
    m = next(x for x in motions(0) if x.name == name)
    files = mmm_samples.write_sample(m, tmp_path)
    assert [f.name for f in files] == [f"{name}_mmm.xml", f"{name}_annotations.json", f"{name}_meta.json"]
    take = next(mmm.read_takes(files[0]))
    p = take.provenance
    assert take.source_fps == pytest.approx(100.0) and p.label == m.label and p.style == m.style
    assert p.dataset == "animgan-sample" and p.subject == m.subject
    assert "<Timestep>0.0100</Timestep>" in files[0].read_text()
    assert len(mmm.read(files[0]).joint_names) == 44
    assert take.times[-1] == pytest.approx(m.times[-1], abs=0.011)
    got = {k: interp1d(take.times, v, axis=0, fill_value="extrapolate")(m.times) for k, v in take.points.items()}
    err = _limb_angles(m.points(), got)
    assert np.median(err) < 1.0 and err.max() < 5.0
    # hips and hands land where the canonical motion has them (same 1.75 m body)
    src = m.points()
    assert np.abs(got["Hips"] - src["Hips"]).max() < 0.005
    # the knee keeps only its hinge: the rest of its (jitter) rotation moves the ankle by ~2.5 cm
    assert np.abs(got["LeftFoot"] - src["LeftFoot"]).max() < 0.04
    fid = np.concatenate(list(fidelity.bone_direction_errors(take).values()))
    assert np.median(fid) < 5.0
    assert clips.take_to_clips(take)
    # the twists survive too: back of each hand (canonical +Y) and the face (canonical +Z)
    idx = np.round(take.times * m.fps).astype(int)
    same = np.abs(idx / m.fps - take.times) < 1e-6  # instants both rates share
    G = kinematics.global_rotations(m.rotations)[idx[same]]
    for point, joint, axis, tol in (
        ("LeftHandUp", "LeftHand", 1, 5.0),
        ("RightHandUp", "RightHand", 1, 5.0),
        ("HeadFront", "Head", 2, 2.0),
    ):
        want = G[:, sk.INDEX[joint], :, axis]
        got_v = (take.points[point] - take.points[joint])[same]
        if point == "HeadFront":  # the eyes sit above the neck joint: keep the forward part
            up = (take.points["HeadTop"] - take.points["Head"])[same]
            got_v = got_v - np.sum(got_v * up, 1, keepdims=True) / np.sum(up * up, 1, keepdims=True) * up
        cos = np.sum(want * got_v, 1) / np.linalg.norm(got_v, axis=1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < tol, point


# ---------------------------------------------------------------------------- the build
def test_build_over_the_shared_kit_folder_validates(kit, tmp_path, capsys):
    from animgan.cli import main

    out = tmp_path / "out"
    assert main(["build", str(kit), "-o", str(out), "--quiet", "--strict", "--workers", "1"]) == 0
    report = json.loads((mf.snapshot(out) / "report.json").read_text())
    assert report["failures"] == []
    assert sorted(Path(p).name for p in report["ignored"]) == ["kit2.asf", "mmm_reference_model.xml"]
    assert main(["validate", "--fk", str(out)]) == 0
    assert f"valid: {out}: 1 rows" in capsys.readouterr().out
