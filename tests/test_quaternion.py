import numpy as np
from scipy.spatial.transform import Rotation

from animgan.ops import quaternion as quat


def test_continuity_removes_sign_flips_and_keeps_rotations():
    rng = np.random.default_rng(1)
    r = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.2, (200, 3)), axis=0))
    q = r.as_quat(scalar_first=True)
    q[rng.random(200) < 0.5] *= -1
    c = quat.make_continuous(q[:, None])[:, 0]
    assert (np.sum(c[1:] * c[:-1], axis=1) >= 0).all()
    assert c[0, 0] >= 0
    np.testing.assert_allclose(np.abs(np.sum(c * q, axis=1)), 1.0, atol=1e-12)


def test_multiply_matches_scipy():
    rng = np.random.default_rng(2)
    a, b = Rotation.random(20, random_state=3), Rotation.random(20, random_state=4)
    got = quat.multiply(a.as_quat(scalar_first=True), b.as_quat(scalar_first=True))
    want = (a * b).as_quat(scalar_first=True)
    np.testing.assert_allclose(np.abs(np.sum(got * want, axis=1)), 1.0, atol=1e-12)
    del rng


def test_yaw_turns_z_towards_x():
    m = quat.to_matrix(quat.yaw(np.pi / 2))
    np.testing.assert_allclose(m @ [0, 0, 1], [1, 0, 0], atol=1e-12)


def test_from_matrix_fast_path_equals_the_checked_one():
    from scipy.spatial.transform import Rotation

    m = Rotation.random(50, random_state=3).as_matrix()
    m[7, :, 1] *= 1.01  # a matrix that is not orthonormal must not take the fast path
    m[9] *= 2.0  # nor a scaled one
    fast = quat.from_matrix(m.reshape(5, 10, 3, 3), orthonormal=True)
    checked = quat.from_matrix(m.reshape(5, 10, 3, 3))
    np.testing.assert_allclose(np.abs(np.einsum("...i,...i->...", fast, checked)), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(fast, axis=-1), 1.0, atol=1e-12)
