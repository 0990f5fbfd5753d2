"""Feet: the source's flat-foot pitch, the floor from planted feet, level toes, and the leg-IK
foot-skate cleanup of generated clips."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from animgan.adapters import bvh
from animgan.core import skeleton as sk
from animgan.ops import clips, contacts, kinematics, resample, retarget

REST = sk.rest_positions()


def _random_pose(T=60, seed=0, scale=0.3):
    rng = np.random.default_rng(seed)
    rot = Rotation.from_rotvec(rng.normal(scale=scale, size=(T * 21, 3))).as_quat(scalar_first=True).reshape(T, 21, 4)
    root = np.tile([0.0, 0.9, 0.0], (T, 1)) + rng.normal(scale=0.05, size=(T, 3))
    return rot, root, rng


@pytest.mark.parametrize("leg", contacts.LEGS, ids=["left", "right"])
def test_two_bone_ik_reaches_what_it_can_and_keeps_the_foot(leg):
    rot, root, rng = _random_pose()
    hip, knee, ankle, _ = leg
    pos = kinematics.forward_kinematics(rot, root)
    target = pos[:, ankle] + rng.normal(scale=0.08, size=(len(rot), 3))
    frames = np.arange(len(rot)) % 3 != 0  # every third frame left alone
    new = contacts.two_bone_ik(rot, root, leg, target, frames)
    got = kinematics.forward_kinematics(new, root)
    reach = np.linalg.norm(target - pos[:, hip], axis=-1)
    length = np.linalg.norm(sk.OFFSETS[knee]) + np.linalg.norm(sk.OFFSETS[ankle])
    ok = frames & (reach < length - 0.01) & (reach > 0.1)
    assert ok.sum() > 10
    assert np.linalg.norm(got[ok, ankle] - target[ok], axis=-1).max() < 1e-6
    g0, g1 = kinematics.global_rotations(rot), kinematics.global_rotations(new)
    assert np.abs(g1[frames, ankle] - g0[frames, ankle]).max() < 1e-9  # the foot keeps its world rotation
    others = [j for j in range(sk.N_JOINTS) if j not in (hip, knee, ankle)]
    assert np.array_equal(new[:, others], rot[:, others]) and np.array_equal(new[~frames], rot[~frames])


def test_sliding_stance_is_planted():
    """A person standing with bent knees while the whole body drifts 0.1 m/s: both feet slide on
    the floor (18 cm); the cleanup holds each ankle where it stands, to under a millimetre."""
    T = 10
    rot = np.zeros((T, 21, 4))
    rot[..., 0] = 1.0
    knee_bend = Rotation.from_euler("x", 25, degrees=True)  # bent knees give the legs slack
    for side in ("Left", "Right"):
        rot[:, sk.INDEX[side + "UpLeg"]] = (knee_bend.inv()).as_quat(scalar_first=True)
        rot[:, sk.INDEX[side + "Leg"]] = (knee_bend * knee_bend).as_quat(scalar_first=True)
        rot[:, sk.INDEX[side + "Foot"]] = (knee_bend.inv()).as_quat(scalar_first=True)
    root = np.zeros((T, 3))
    root[:, 2] = np.arange(T) * 0.1 / 5.0
    pos = kinematics.forward_kinematics(rot, root)
    root[:, 1] -= contacts.height_above_stance(pos).min()  # feet flat on y = 0
    pos = kinematics.forward_kinematics(rot, root)
    ankles = [leg[2] for leg in contacts.LEGS]
    assert contacts.foot_contacts(pos, 5.0).all()
    new, info = contacts.clean_foot_skating(rot, root, 5.0)
    got = kinematics.forward_kinematics(new, root)
    drift = np.linalg.norm(got[:, ankles][:, :, [0, 2]] - got[:1, ankles][:, :, [0, 2]], axis=-1)
    assert drift.max() < 0.001 and np.linalg.norm(pos[-1, ankles] - pos[0, ankles], axis=-1).min() > 0.15
    assert info["frames_edited"] == 2 * T and info["contact_left"] == info["contact_right"] == 1.0
    np.testing.assert_allclose(got[:, ankles, 1], pos[:, ankles, 1], atol=1e-9)  # heights kept


def test_swinging_foot_is_left_alone():
    rot, root, _ = _random_pose(T=20, seed=1, scale=0.05)
    root[:, 1] += 0.5  # both feet well off the floor
    new, info = contacts.clean_foot_skating(rot, root, 5.0)
    assert info["frames_edited"] == 0 and np.abs(np.abs(np.sum(new * rot, -1)) - 1).max() < 1e-12


def test_flat_foot_pitch_from_the_lowest_ankle_frames():
    T = 50
    rng = np.random.default_rng(0)
    ankle = np.zeros((T, 3))
    ankle[:, 1] = 0.08 + np.abs(rng.normal(scale=0.1, size=T))
    ankle[:5, 1] = 0.08  # standing: the lowest frames
    pitch = np.where(np.arange(T) < 5, np.radians(40.0), np.radians(70.0))
    ball = ankle + 0.12 * np.stack([np.zeros(T), -np.sin(pitch), np.cos(pitch)], axis=1)
    pts = {"LeftFoot": ankle, "LeftToeBase": ball, "RightFoot": ankle, "RightToeBase": ball}
    assert np.degrees(retarget.flat_foot_pitch(pts)) == pytest.approx(40.0, abs=1e-6)
    assert retarget.flat_foot_pitch({"LeftFoot": ankle, "RightFoot": ankle}) is None  # no balls
    assert np.degrees(retarget.CANONICAL_FOOT_PITCH) == pytest.approx(20.1, abs=0.1)


def test_rest_pose_gives_the_pitch_when_it_stands(sample_corpus, shared_data):
    own = next((sample_corpus / "bvh").glob("*.bvh"))
    b = bvh.read(own)
    assert np.degrees(bvh.analyse_rig(b).foot_pitch) == pytest.approx(
        np.degrees(retarget.CANONICAL_FOOT_PITCH), abs=0.1
    )
    cmu = bvh.read(shared_data / "bvh" / "cmu_01_01.bvh")
    assert 10 < np.degrees(bvh.analyse_rig(cmu).foot_pitch) < 16
    bandai = bvh.read(shared_data / "bvh" / "dataset-1_walk_normal_001.bvh")
    assert bvh.analyse_rig(bandai).foot_pitch is None  # its rest pose points the feet up


def test_real_walk_stands_flat_on_the_floor(shared_data):
    """Bandai-Namco's ball sits 40 degrees below its ankle: copied as it is, the canonical foot
    stood on its toes and, with rigid toes digging in at push-off, the whole walk 9 cm up.
    Planted feet now stand within 3 cm of the canonical standing height, nothing sinks in."""
    f = shared_data / "bvh" / "dataset-1_walk_normal_001.bvh"
    take = next(bvh.read_takes(f))
    c = clips.take_to_clips(take)[0]
    pos = kinematics.forward_kinematics(c.rotations.astype(float), c.root_position.astype(float), with_end_sites=True)
    names = [n for n in retarget.BODY_POINTS if n in take.points]
    stack = np.stack([take.points[n] for n in names], axis=1)
    _, pts = resample.resample(stack, take.times, take.source_fps)
    planted = contacts.source_contacts({n: pts[:, i] for i, n in enumerate(names)}, 5.0)[: c.n_frames]
    assert planted.mean() > 0.3
    above = contacts.height_above_stance(pos[:, :21])[planted]
    assert np.abs(np.median(above)) < 0.03 and np.percentile(np.abs(above), 90) < 0.05
    assert pos[:, list(sk.FOOT_JOINTS) + [24, 25], 1].min() > -clips.MAX_DIG_M - 1e-6
    # the stance foot is flat: ankle -> ball pitch near the canonical 20 degrees, not 40
    legs = contacts.LEGS
    pitch = np.stack([retarget.pitch_below_level(pos[:, a], pos[:, t]) for _, _, a, t in legs], axis=1)
    assert abs(np.degrees(np.median(pitch[planted])) - np.degrees(retarget.CANONICAL_FOOT_PITCH)) < 10
    # the old reading (directions copied) is what the test would catch
    old_rot, _ = retarget.solve({n: pts[:, i] for i, n in enumerate(names)})
    old = kinematics.forward_kinematics(old_rot, np.zeros((len(old_rot), 3)))
    old_pitch = np.stack([retarget.pitch_below_level(old[:, a], old[:, t]) for _, _, a, t in legs], axis=1)
    assert np.degrees(np.median(old_pitch[: c.n_frames][planted])) - np.degrees(retarget.CANONICAL_FOOT_PITCH) > 10


def test_toes_on_the_floor_bend_level():
    T = 4
    rot = np.zeros((T, 21, 4))
    rot[..., 0] = 1.0
    down = Rotation.from_euler("x", 50, degrees=True).as_quat(scalar_first=True)  # toes down
    foot = sk.INDEX["LeftFoot"]
    rot[:, foot] = down
    root = np.zeros((T, 3))
    pos = kinematics.forward_kinematics(rot, root)
    toe = sk.INDEX["LeftToeBase"]
    root[:, 1] = -pos[:, toe, 1]  # the ball on the floor
    root[2:, 1] += 0.3  # ... and then lifted off it
    new = contacts.level_toes(rot, root)
    p0 = kinematics.forward_kinematics(rot, root, with_end_sites=True)
    p1 = kinematics.forward_kinematics(new, root, with_end_sites=True)
    tip = sk.N_JOINTS + list(sk.END_SITES).index(toe)
    assert (p0[:2, tip, 1] < -0.05).all()  # rigid toes dug in
    np.testing.assert_allclose(p1[:2, tip, 1], p1[:2, toe, 1], atol=1e-9)  # now level with the ball
    np.testing.assert_allclose(p1[2:], p0[2:], atol=1e-12)  # a lifted foot keeps them
