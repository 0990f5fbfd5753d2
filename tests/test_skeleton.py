import numpy as np

from animgan.core import skeleton as sk
from animgan.ops import kinematics
from animgan.ops import quaternion as quat


def test_contract_order_and_parents():
    assert sk.JOINTS[:5] == ("Hips", "Spine", "Chest", "Neck", "Head")
    assert len(sk.JOINTS) == 21
    expect = {
        "LeftShoulder": "Chest",
        "LeftArm": "LeftShoulder",
        "LeftHand": "LeftForeArm",
        "RightShoulder": "Chest",
        "LeftUpLeg": "Hips",
        "RightToeBase": "RightFoot",
        "Head": "Neck",
    }
    for child, parent in expect.items():
        assert sk.JOINTS[sk.PARENTS[sk.INDEX[child]]] == parent


def test_rest_pose_is_a_t_pose_facing_z_with_left_at_plus_x():
    rest = sk.rest_positions()
    i = sk.INDEX
    assert rest[i["LeftHand"], 0] > 0.7 and rest[i["RightHand"], 0] < -0.7  # arms out along X
    assert abs(rest[i["LeftHand"], 1] - rest[i["LeftArm"], 1]) < 1e-9  # horizontal
    assert rest[i["LeftToeBase"], 2] > 0.1  # toes point +Z
    assert abs(rest[i["LeftToeBase"], 1]) < 1e-9  # on the ground
    assert abs(rest[i["LeftArm"], 1] - 0.818 * 1.75) < 1e-6  # Winter shoulder height
    assert abs(rest[0, 1] - 0.530 * 1.75) < 1e-6  # Winter hip height
    np.testing.assert_allclose(rest[list(sk.MIRROR)] * [-1, 1, 1], rest, atol=1e-12)  # symmetric


def test_bone_lengths_never_vary():
    rng = np.random.default_rng(0)
    q = quat.normalize(rng.normal(size=(50, 21, 4)))
    pos = kinematics.forward_kinematics(q, rng.normal(size=(50, 3)))
    for j, p in enumerate(sk.PARENTS):
        if p >= 0:
            lengths = np.linalg.norm(pos[:, j] - pos[:, p], axis=1)
            np.testing.assert_allclose(lengths, np.linalg.norm(sk.OFFSETS[j]), atol=1e-9)


def test_mirror_is_an_involution():
    assert tuple(sk.MIRROR[m] for m in sk.MIRROR) == tuple(range(21))
    assert set(sk.LOWER_BODY) | set(sk.UPPER_BODY) == set(range(21))
