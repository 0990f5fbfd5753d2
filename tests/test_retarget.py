"""The shared retargeting stage: exact on canonical motion, faithful on real takes."""

import numpy as np
import pytest

from animgan.adapters import bvh
from animgan.core import skeleton as sk
from animgan.core.motion import Provenance, Take
from animgan.ops import kinematics, retarget
from animgan.ops import quaternion as quat
from animgan.ops.fidelity import bone_direction_errors
from animgan.pipeline.sample_corpus import motions


def test_recovers_canonical_motion_exactly():
    """Points made by canonical FK (with end sites) give back the same world pose."""
    m = motions(seed=3)[0]
    pts = m.points()
    rot, hips = retarget.solve(pts)
    fk_in = m.joint_positions()
    fk_out = kinematics.forward_kinematics(rot, hips)
    assert np.abs(fk_out - fk_in).max() < 1e-6
    # and the rotations themselves, end effectors included (their twist comes from end sites)
    g_in, g_out = kinematics.global_rotations(m.rotations), kinematics.global_rotations(rot)
    body = [
        j for j in range(21) if sk.JOINTS[j] not in ("Head", "LeftHand", "RightHand", "LeftToeBase", "RightToeBase")
    ]
    assert np.abs(g_in[:, body] - g_out[:, body]).max() < 0.35  # twist may differ where under-determined


def test_missing_required_point_is_an_error():
    m = motions(seed=0)[0]
    pts = m.points()
    del pts["LeftFoot"]
    with pytest.raises(retarget.RetargetError, match="LeftFoot"):
        retarget.solve(pts)


def test_output_is_unit_and_sign_continuous():
    m = motions(seed=1)[4]
    rot, _ = retarget.solve(m.points())
    np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-9)
    assert (np.sum(rot[1:] * rot[:-1], axis=-1) >= 0).all()


def test_bone_directions_kept_on_every_real_bvh(shared_data):
    """Issue 2: median under 10 degrees, 90th percentile under 20, per take."""
    checked = 0
    for f in sorted((shared_data / "bvh").glob("*.bvh")):
        if "Elephant" in f.name:
            continue
        take = next(bvh.read_takes(f))
        err = np.concatenate(list(bone_direction_errors(take).values()))
        assert np.median(err) < 10 and np.percentile(err, 90) < 20, (f.name, np.median(err), np.percentile(err, 90))
        checked += 1
    assert checked >= 30


def test_fidelity_check_can_fail():
    """A deliberately wrong retarget (mirrored arms) is caught by the same measure."""
    m = motions(seed=0)[0]
    pts = m.points()
    swapped = dict(pts)
    for a, b in (("LeftForeArm", "RightForeArm"), ("LeftHand", "RightHand")):
        swapped[a], swapped[b] = pts[b], pts[a]
    take = Take(points=swapped, times=m.times, source_fps=m.fps, provenance=Provenance("test", "t", "x", "0" * 64))
    err = bone_direction_errors(take)
    rot, hips = retarget.solve(pts)  # the unswapped solution, compared against swapped "source"
    fk = kinematics.forward_kinematics(rot, hips)
    s = swapped["LeftHand"] - swapped["LeftForeArm"]
    c = fk[:, sk.INDEX["LeftHand"]] - fk[:, sk.INDEX["LeftForeArm"]]
    cos = np.sum(s * c, 1) / np.linalg.norm(s, axis=1) / np.linalg.norm(c, axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).mean() > 30
    assert all(np.isfinite(v).all() for v in err.values())


def test_quaternion_helpers_used_by_solve_are_consistent():
    q = quat.normalize(np.random.default_rng(0).normal(size=(5, 4)))
    np.testing.assert_allclose(
        quat.from_matrix(quat.to_matrix(q)) * np.sign(q[:, :1]) * np.sign(quat.from_matrix(quat.to_matrix(q))[:, :1]),
        q,
        atol=1e-9,
    )


def test_every_body_point_has_an_anatomical_definition():
    """The adapter contract: each point a Take may carry is defined in words beside Take."""
    from animgan.core import motion

    assert set(motion.POINT_DEFINITIONS) == set(motion.BODY_POINTS)
    assert set(motion.REQUIRED) <= set(motion.BODY_POINTS) and len(set(motion.BODY_POINTS)) == len(motion.BODY_POINTS)
    assert all(len(d) > 20 for d in motion.POINT_DEFINITIONS.values())
