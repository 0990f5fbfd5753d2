"""STC-GAN's generator that turns its reference (networks.Generator with `reference`), the
quaternion maths it rests on, and the foot-contact term (model/losses.py)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from scipy.spatial.transform import Rotation  # noqa: E402

from animgan.core import skeleton as sk  # noqa: E402
from animgan.model import fk  # noqa: E402
from animgan.model.config import REFERENCE_SPREAD_M, TrainConfig, settle_config  # noqa: E402
from animgan.model.losses import contact_mask, foot_loss  # noqa: E402
from animgan.model.networks import Generator  # noqa: E402


def _quats(rng: np.random.Generator, shape: tuple[int, ...]) -> torch.Tensor:
    q = rng.normal(size=shape + (4,))
    return torch.from_numpy(q / np.linalg.norm(q, axis=-1, keepdims=True))


def test_quat_multiply_is_scipys_composition():
    rng = np.random.default_rng(0)
    a, b = _quats(rng, (50,)), _quats(rng, (50,))
    got = fk.quat_multiply(a, b).numpy()
    ra = Rotation.from_quat(a.numpy()[:, [1, 2, 3, 0]])
    rb = Rotation.from_quat(b.numpy()[:, [1, 2, 3, 0]])
    want = (ra * rb).as_quat()[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(np.abs((got * want).sum(-1)), 1.0, atol=1e-12)  # same rotation, any sign


def test_rotation_6d_is_continuous_over_the_sign_of_q():
    q = _quats(np.random.default_rng(1), (10, 21))
    six = fk.rotation_6d(q)
    assert six.shape == (10, 21, 6)
    torch.testing.assert_close(six, fk.rotation_6d(-q))
    m = fk.quat_to_matrix(q)
    torch.testing.assert_close(six[..., :3], m[..., :, 0])  # the first column, then the second
    torch.testing.assert_close(six[..., 3:], m[..., :, 1])


def test_reference_generator_turns_its_reference():
    torch.manual_seed(0)
    g = Generator("stc", hidden=16, reference=True).eval()
    ref = _quats(np.random.default_rng(2), (2, 9, 21)).float()
    codes, labels = torch.randn(2, 9, 20), torch.zeros(2, dtype=torch.long)
    z1, z2 = torch.randn(2, 9, 30), torch.randn(2, 9, 30)
    out = g(codes, labels, z1, ref)
    assert out.shape == (2, 9, 21, 4)
    torch.testing.assert_close(out.norm(dim=-1), torch.ones(2, 9, 21))
    assert not torch.allclose(out, g(codes, labels, z2, ref))  # the noise reaches the output
    with torch.no_grad():  # with a zero output layer the delta is the identity: the reference itself
        g.fc_out.weight.zero_()
        g.fc_out.bias.zero_()
    np.testing.assert_allclose((g(codes, labels, z1, ref) * ref).sum(-1).abs().detach().numpy(), 1.0, atol=1e-6)
    with pytest.raises(ValueError, match="reference="):
        g(codes, labels, z1)
    with pytest.raises(ValueError, match="only STC-GAN"):
        Generator("cgan", n_labels=3, reference=True)


def test_settings_of_the_reference_generator():
    stc = settle_config(TrainConfig(model="stc"), pose_spread=0.03, label_spread=0.2)
    assert (stc.g_input, stc.ms_target, stc.ms_form, stc.noise) == ("reference", REFERENCE_SPREAD_M, "joints", "clip")
    assert stc.ms_weight > 0 and stc.foot_weight > 0 and stc.aux_weight == 1.0
    cgan = settle_config(TrainConfig(model="cgan"), pose_spread=0.03, label_spread=0.2)
    assert (cgan.g_input, cgan.foot_weight, cgan.ms_target, cgan.aux_weight) == ("codes", 0.0, 0.2, 0.0)
    with pytest.raises(ValueError, match="C-GAN has no reference"):
        settle_config(TrainConfig(model="cgan", g_input="reference"), 0.03, 0.2)
    old = TrainConfig.from_dict({"model": "stc", "ms_weight": 0.0})  # a checkpoint from before
    assert (old.g_input, old.foot_weight, old.ms_form, old.aux_weight) == ("codes", 0.0, "joints", 0.0)


def _standing(frames: int) -> tuple[torch.Tensor, torch.Tensor]:
    rot = torch.zeros(1, frames, sk.N_JOINTS, 4, dtype=torch.float64)
    rot[..., 0] = 1.0
    root = torch.tensor([0.0, float(sk.OFFSETS[0, 1]), 0.0], dtype=torch.float64).expand(1, frames, 3)
    return fk.forward_kinematics(rot), root.clone()


def test_foot_loss_holds_planted_feet_only():
    pos, root = _standing(6)
    mask = torch.ones(1, 6, dtype=torch.float64)
    assert contact_mask(pos, root).all()  # the rest pose stands on the floor
    root[:, 3:, 1] += 0.3  # a jump: frames 3-5 in the air
    on = contact_mask(pos, root)
    assert on[0, :3].all() and not on[0, 3:].any()
    assert float(foot_loss(pos, pos, root, mask)) == 0.0
    left_foot = sk.INDEX["LeftFoot"]
    airborne = pos.clone()
    airborne[:, 3:, left_foot, 0] += 0.2  # a foot moved while in the air: free
    assert float(foot_loss(pos, airborne, root, mask)) == 0.0
    planted = pos.clone()
    planted[:, 1, left_foot, 0] += 0.2  # a foot moved while planted: 0.04 m^2 over 12 contact samples
    assert float(foot_loss(pos, planted, root, mask)) == pytest.approx(0.04 / 12)
    assert float(foot_loss(pos, planted, root, mask, scale=2.0)) == pytest.approx(0.02 / 12)
    mask[:, 1] = 0.0  # a padded frame does not count
    assert float(foot_loss(pos, planted, root, mask)) == 0.0


def test_diversity_per_part_asks_every_part_to_vary():
    from animgan.model.steps import reference_diversity

    a = torch.zeros(1, 4, sk.N_JOINTS, 3)
    mask = torch.ones(1, 4)
    hands = a.clone()
    hands[..., [sk.INDEX["LeftHand"], sk.INDEX["RightHand"]], 0] += 0.5  # only the hands differ, by 50 cm
    # over all joints that is 0.5 * 2 / 21 = 4.8 cm of mean distance: a 4 cm target is met
    assert float(reference_diversity(a, hands, mask, 0.04, "joints")) == 0.0
    # per part the hands are met, arms, legs and spine not at all
    assert float(reference_diversity(a, hands, mask, 0.04, "parts")) == pytest.approx(0.75)
    everywhere = a + torch.tensor([0.05, 0.0, 0.0])
    assert float(reference_diversity(a, everywhere, mask, 0.04, "parts")) == 0.0
    half = everywhere * 0.5  # 2.5 cm everywhere: each hinge at 1 - 2.5 / 4
    assert float(reference_diversity(a, half, mask, 0.04, "parts")) == pytest.approx(0.375)
    assert float(reference_diversity(a, half, torch.zeros(1, 4), 0.04, "parts")) == 1.0  # no valid frame


def test_frames_discriminator_reads_each_frames_condition():
    from animgan.model.networks import Discriminator

    torch.manual_seed(0)
    rot = _quats(np.random.default_rng(3), (2, 8, 21)).float()
    codes, labels, mask = torch.randn(2, 8, 20), torch.zeros(2, dtype=torch.long), torch.ones(2, 8)
    shuffled = codes[:, torch.randperm(8)]  # the same codes in another order: the same clip mean
    pooled = Discriminator("stc", channels=8, cond_mode="concat").eval()
    torch.testing.assert_close(pooled(rot, codes, labels, mask), pooled(rot, shuffled, labels, mask))
    frames = Discriminator("stc", channels=8, cond_mode="frames").eval()
    assert not torch.allclose(frames(rot, codes, labels, mask), frames(rot, shuffled, labels, mask))


def test_a_generator_that_moves_the_root_keeps_the_feet_in_the_world():
    from animgan.model.networks import split_output

    torch.manual_seed(0)
    g = Generator("stc", hidden=16, reference=True, root_m=0.1).eval()
    ref = _quats(np.random.default_rng(4), (2, 6, 21)).float()
    rot, offset = split_output(g(torch.randn(2, 6, 20), torch.zeros(2, dtype=torch.long), torch.randn(2, 6, 30), ref))
    assert rot.shape == (2, 6, 21, 4) and offset is not None and offset.shape == (2, 6, 3)
    assert float(offset.abs().max()) == 0.0  # starts on the reference's own root track
    with torch.no_grad():
        g.fc_root.bias.fill_(100.0)
    _, far = split_output(g(torch.randn(2, 6, 20), torch.zeros(2, dtype=torch.long), torch.randn(2, 6, 30), ref))
    assert float(far.max()) <= 0.1 + 1e-6  # never more than root_m per axis
    pos, root = _standing(4)
    mask = torch.ones(1, 4, dtype=torch.float64)
    down = torch.tensor([0.0, -0.05, 0.0], dtype=torch.float64).expand(1, 4, 3)
    crouched = pos.clone()
    crouched[..., 1] += 0.05  # the pelvis 5 cm lower, every joint 5 cm higher relative to it
    assert float(foot_loss(pos, crouched, root, mask, root_offset=down)) == pytest.approx(0.0, abs=1e-12)
    assert float(foot_loss(pos, crouched, root, mask)) == pytest.approx(0.05**2)  # the same, with no move
    with pytest.raises(ValueError, match="only STC-GAN"):
        Generator("cgan", n_labels=2, root_m=0.1)
