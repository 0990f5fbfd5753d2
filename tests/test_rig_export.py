"""Export onto the user's own rig: every mapped bone of the rig points where the canonical bone
points, on rigs with other names, Euler orders, units, Z-up and non-T-pose rest poses."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from animgan.adapters import bvh
from animgan.core import skeleton as sk
from animgan.formats import bvh as bvh_format
from animgan.ops import bvh_kinematics, kinematics, rig_export, rigmap
from animgan.ops.retarget import CANONICAL_LEG
from animgan.pipeline.sample_corpus import make_motion
from animgan.pipeline.samples import bvh as bvh_samples

BONES = [
    ("LeftArm", "LeftForeArm"),
    ("LeftForeArm", "LeftHand"),
    ("RightArm", "RightForeArm"),
    ("RightUpLeg", "RightLeg"),
    ("RightLeg", "RightFoot"),
    ("LeftUpLeg", "LeftLeg"),
    ("Neck", "Head"),
]


@pytest.fixture(scope="module")
def motion():
    return make_motion("walk", "neutral", 5.0, 8.0, np.random.default_rng(0))


def _export(template, rot, root):
    m = rigmap.map_rig(rigmap.Rig.of(template))
    up = bvh.detect_up(bvh_kinematics.world(template)[0], m)
    out = bvh_format.parse(bvh_format.format_bvh(rig_export.to_bvh(rot, root, template, up)))
    pos, _ = bvh_kinematics.world(out)
    return pos @ up.T, m, out


def _bone_error(pos, m, rot, root):
    fk = kinematics.forward_kinematics(rot, root)
    worst = 0.0
    for a, b in BONES:
        s = pos[:, m.nodes[b]] - pos[:, m.nodes[a]]
        c = fk[:, sk.INDEX[b]] - fk[:, sk.INDEX[a]]
        cos = np.sum(s * c, 1) / np.linalg.norm(s, axis=1) / np.linalg.norm(c, axis=1)
        worst = max(worst, float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max()))
    return worst


@pytest.mark.parametrize("rig", sorted(bvh_samples.SAMPLE_RIGS))
def test_sample_rigs(motion, rig):
    rot, root = motion
    template = bvh_samples.rig_bvh(rot[:2], root[:2], 30.0, rig)
    pos, m, out = _export(template, rot, root)
    joints = lambda b: [nm for nm, e in zip(b.names, b.is_end) if not e]  # noqa: E731
    assert joints(out) == joints(template) and out.n_frames == len(rot)
    assert _bone_error(pos, m, rot, root) < 0.01
    # the hips follow the canonical hips, in the rig's units (leg-length ratio)
    rest = rigmap.Rig.of(template).rest_positions()
    leg = np.linalg.norm(rest[m.nodes["LeftLeg"]] - rest[m.nodes["LeftUpLeg"]]) + np.linalg.norm(
        rest[m.nodes["LeftFoot"]] - rest[m.nodes["LeftLeg"]]
    )
    np.testing.assert_allclose(pos[:, m.nodes["Hips"]] / leg, root / CANONICAL_LEG, atol=1e-6)


@pytest.mark.parametrize(
    "name",
    [
        "cmu_01_01.bvh",
        "test_freebvh.bvh",
        "dataset-1_walk_normal_001.bvh",
        "test_mocapbank.bvh",
        "pybvh_bvh_test3_60j.bvh",
    ],
)
def test_real_rigs(shared_data, motion, name):
    """CMU, Mixamo, Bandai (rest pose with every bone along X), mocapbank, a Z-up 60-joint rig."""
    rot, root = motion
    pos, m, _ = _export(bvh.read(shared_data / "bvh" / name), rot, root)
    assert _bone_error(pos, m, rot, root) < 0.01


@pytest.mark.blender
def test_rig_export_in_blender(shared_data, motion, tmp_path):
    if shutil.which("blender") is None:
        pytest.skip("blender is not installed")
    from test_blender import TO_BLENDER, blender_import_any

    rot, root = motion
    template = bvh.read(shared_data / "bvh" / "test_freebvh.bvh")
    m = rigmap.map_rig(rigmap.Rig.of(template))
    up = bvh.detect_up(bvh_kinematics.world(template)[0], m)
    f = tmp_path / "mixamo.bvh"
    bvh_format.write(f, rig_export.to_bvh(rot, root, template, up))
    heads = blender_import_any(f)
    pos = {k: np.asarray(v) @ TO_BLENDER for k, v in heads.items()}  # Blender -> file axes
    fk = kinematics.forward_kinematics(rot, root)
    for a, b in BONES:
        s = (pos[template.names[m.nodes[b]]] - pos[template.names[m.nodes[a]]]) @ up.T
        c = fk[:, sk.INDEX[b]] - fk[:, sk.INDEX[a]]
        cos = np.sum(s * c, 1) / np.linalg.norm(s, axis=1) / np.linalg.norm(c, axis=1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5, (a, b)
