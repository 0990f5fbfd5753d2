"""Any humanoid rig maps onto the canonical joints: names, topology fallback, user mapping."""

import json

import numpy as np
import pytest

from animgan.adapters import bvh
from animgan.adapters.base import AdapterError
from animgan.formats import bvh as bvh_format
from animgan.ops import rigmap

EXPECT = {
    "cmu_01_01.bvh": {
        "Hips": "Hips",
        "LeftShoulder": "LeftShoulder",
        "LeftArm": "LeftArm",
        "LeftHand": "LeftHand",
        "LeftUpLeg": "LeftUpLeg",
        "LeftFoot": "LeftFoot",
        "Neck": "Neck",
    },
    "test_mocapbank.bvh": {
        "LeftShoulder": "LeftCollar",
        "LeftArm": "LeftShoulder",
        "LeftForeArm": "LeftElbow",
        "LeftHand": "LeftWrist",
        "LeftUpLeg": "LeftHip",
        "LeftLeg": "LeftKnee",
        "LeftFoot": "LeftAnkle",
    },
    "dataset-1_walk_normal_001.bvh": {
        "Hips": "Hips",
        "LeftShoulder": "Shoulder_L",
        "LeftArm": "UpperArm_L",
        "LeftForeArm": "LowerArm_L",
        "RightHand": "Hand_R",
        "LeftUpLeg": "UpperLeg_L",
    },
    "test_freebvh.bvh": {
        "Hips": "mixamorig:Hips",
        "LeftArm": "mixamorig:LeftArm",
        "LeftHand": "mixamorig:LeftHand",
        "LeftShoulder": "mixamorig:LeftShoulder",
        "Head": "mixamorig:Head",
    },
    "ganimator_mixamo_Joe_Walk-In-Circle.bvh": {"LeftHand": "mixamorig7:LeftHand", "Neck": "mixamorig7:Neck"},
    "AV_8Walk_Meredith_HVHA_Rep1.bvh": {"LeftHand": "LeftHand", "LeftShoulder": "LeftShoulder", "Head": "Head"},
    "bvhtoolbox_walk01.bvh": {"LeftArm": "LeftArm", "RightFoot": "RightFoot", "Neck": "Neck"},
}


@pytest.mark.parametrize("name", sorted(EXPECT))
def test_names_map_real_rigs(shared_data, name):
    b = bvh.read(shared_data / "bvh" / name)
    m = rigmap.map_rig(rigmap.Rig.of(b))
    got = {k: b.names[v] for k, v in m.nodes.items()}
    for k, v in EXPECT[name].items():
        assert got[k] == v, (k, got[k], v)


def test_side_conventions():
    for name, side in [
        ("LeftArm", "Left"),
        ("UpperArm_L", "Left"),
        ("Bip01_R_Thigh", "Right"),
        ("L_Knee", "Left"),
        ("thigh.L", "Left"),
        ("mixamorig:RightHand", "Right"),
        ("lShldr", "Left"),
        ("Spine", None),
        ("RHipJoint", "Right"),
        ("Hand.R", "Right"),
    ]:
        assert rigmap.side_of(name) == side, name


def _anonymise(b: bvh_format.Bvh) -> bvh_format.Bvh:
    names = [f"bone{i:02d}" if not e else n for i, (n, e) in enumerate(zip(b.names, b.is_end))]
    return bvh_format.Bvh(names, b.parents, b.offsets, b.channels, b.is_end, b.frame_time, b.motion)


@pytest.mark.parametrize("name", ["cmu_01_01.bvh", "test_freebvh.bvh", "bvhtoolbox_walk01.bvh", "test_mocapbank.bvh"])
def test_topology_fallback_agrees_with_names(shared_data, name):
    b = bvh.read(shared_data / "bvh" / name)
    by_names = rigmap.map_by_names(rigmap.Rig.of(b)).nodes
    anon = _anonymise(b)
    with pytest.raises(rigmap.RigError):
        rigmap.map_by_names(rigmap.Rig.of(anon))
    by_topo = rigmap.map_rig(rigmap.Rig.of(anon)).nodes
    core = [
        "Hips",
        "Head",
        "LeftArm",
        "LeftForeArm",
        "LeftHand",
        "RightHand",
        "LeftUpLeg",
        "LeftLeg",
        "LeftFoot",
        "RightFoot",
    ]
    assert {k: by_topo[k] for k in core} == {k: by_names[k] for k in core}


def test_anonymous_rig_converts_end_to_end(shared_data, tmp_path):
    b = _anonymise(bvh.read(shared_data / "bvh" / "cmu_01_01.bvh"))
    f = tmp_path / "anon.bvh"
    bvh_format.write(f, b)
    take = next(bvh.read_takes(f))
    assert take.provenance.meta["mapping"] == "topology"


def test_user_mapping_overrides(shared_data, tmp_path):
    src = shared_data / "bvh" / "test_mocapbank.bvh"
    mapping = tmp_path / "map.json"
    mapping.write_text(json.dumps({"LeftArm": "LeftCollar"}))
    take = next(bvh.read_takes(src, joint_map=mapping))
    assert take.provenance.meta["joints"]["LeftArm"] == "LeftCollar"
    mapping.write_text(json.dumps({"LeftArm": "NoSuchJoint"}))
    with pytest.raises(AdapterError, match="NoSuchJoint"):
        next(bvh.read_takes(src, joint_map=mapping))


def test_non_humanoid_refused_with_reason(shared_data):
    with pytest.raises(AdapterError, match="not a humanoid"):
        next(bvh.read_takes(shared_data / "bvh" / "ganimator_truebones_Elephant_idle1.bvh"))


def test_rig_without_limbs_refused(tmp_path):
    f = tmp_path / "stick.bvh"
    f.write_text(
        "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
        "End Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n0 0 0\n"
    )
    with pytest.raises(AdapterError, match="humanoid"):
        next(bvh.read_takes(f))


def test_units_and_up_axis_detected(shared_data):
    metas = {
        f: next(bvh.read_takes(shared_data / "bvh" / f)).provenance.meta
        for f in ("cmu_01_01.bvh", "dataset-1_walk_normal_001.bvh", "pybvh_bvh_test3_60j.bvh")
    }
    assert metas["cmu_01_01.bvh"]["unit"] == "cmu"
    assert metas["dataset-1_walk_normal_001.bvh"]["unit"] == "cm"
    assert metas["pybvh_bvh_test3_60j.bvh"]["up_axis"] == "z"
    for m in metas.values():
        assert 0.7 < m["source_leg_m"] < 1.0


def test_interpolate_chain():
    rest = np.array([[0, 0, 0], [0, 1, 0], [0, 3, 0.0]])
    pos = rest[None].repeat(2, 0)
    np.testing.assert_allclose(rigmap.interpolate_chain(pos, [0, 1, 2], rest, 0.5)[0], [0, 1.5, 0])


def test_hunched_person_is_not_mistaken_for_a_quadruped(shared_data):
    """Xia's 'old' jump is bent far forward; human proportions keep it in."""
    f = shared_data / "corpora" / "xia_style" / "old_16_000.bvh"
    take = next(bvh.read_takes(f))
    assert take.provenance.meta["trunk_to_leg"] < 0.8
