"""Evaluation metrics and recogniser (model/evaluate.py, model/recogniser.py) on synthetic data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from animgan.core import skeleton as sk
from animgan.model import evaluate as ev
from animgan.model import recogniser as rec
from animgan.ops import kinematics


def _feats(n=300, d=8, seed=0):
    return np.random.default_rng(seed).normal(size=(n, d))


def test_fid_of_a_set_with_itself_is_zero():
    f = _feats()
    assert abs(ev.fid(f, f)) < 1e-6


def test_fid_grows_with_shift():
    a, b = _feats(seed=0), _feats(seed=1)
    base = ev.fid(a, b)
    assert ev.fid(a, b + 0.5) > base + 0.5 * 8 * 0.5  # ||mu shift||^2 = 8 * 0.25 = 2
    assert ev.fid(a, b + 2.0) > ev.fid(a, b + 0.5)


def test_identical_features_have_zero_diversity_and_multimodality():
    f = np.ones((50, 8))
    rng = np.random.default_rng(0)
    assert ev.diversity(f, rng) == 0.0
    assert ev.multimodality(f, np.arange(50) % 5, rng) == 0.0
    assert ev.diversity(_feats(), rng) > 1.0


def test_interval():
    iv = ev.interval([1.0, 2.0, 3.0])
    assert iv["mean"] == 2.0 and iv["lo"] < 2.0 < iv["hi"]
    assert ev.interval([np.nan])["mean"] is None


def test_dtw_identity_symmetry_and_warp():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(20, 5, 3)), rng.normal(size=(13, 5, 3))
    assert ev.dtw(a, a) == 0.0
    assert ev.dtw(a, b) == pytest.approx(ev.dtw(b, a))
    assert ev.dtw(a, np.repeat(a, 2, axis=0)) == 0.0  # time-stretched copy: free under DTW
    assert ev.dtw(a, b) > 0.1


def _walk(t=40, seed=0, amp=0.5):
    """A smooth synthetic clip: legs and arms swing sinusoidally, root moves forward."""
    ph = np.linspace(0, 4 * np.pi, t) + seed
    rot = np.tile([1.0, 0.0, 0.0, 0.0], (t, sk.N_JOINTS, 1))
    for j, s in (
        (sk.INDEX["LeftUpLeg"], 1),
        (sk.INDEX["RightUpLeg"], -1),
        (sk.INDEX["LeftArm"], -1),
        (sk.INDEX["RightArm"], 1),
    ):
        half = s * amp * np.sin(ph) / 2  # rotation about X
        rot[:, j] = np.stack([np.cos(half), np.sin(half), 0 * ph, 0 * ph], -1)
    root = np.stack([0 * ph, np.full(t, sk.OFFSETS[0, 1]), np.linspace(0, 4, t)], -1)
    return rot, root


def test_bone_length_is_exact_for_canonical_clips():
    rot, root = _walk()
    noisy = ev.add_rotation_noise(rot, 0.3, np.random.default_rng(0))
    for r in (rot, noisy):
        assert ev.bone_length_error(kinematics.forward_kinematics(r, root)) < 1e-9
    pos = kinematics.forward_kinematics(rot, root)
    pos[:, sk.INDEX["LeftHand"]] += 0.1  # a stretched bone is seen
    assert ev.bone_length_error(pos) > 0.05


def test_noisy_baseline_is_worse_on_jitter_speed_and_recogniser():
    # Two classes: big swings vs small swings; the recogniser learns them in a few epochs.
    rng = np.random.default_rng(0)
    clips = [(_walk(30, seed=s, amp=a), lab) for s in np.linspace(0, 6, 12) for lab, a in ((0, 0.9), (1, 0.15))]
    seqs = [rec.hip_relative(r, p) for (r, p), _ in clips]
    y = np.array([lab for _, lab in clips])
    torch.manual_seed(0)
    model, _ = rec.train_recogniser(seqs, y, ["big", "small"], epochs=30, batch=4, lr=5e-3)
    clean_acc = rec.accuracy(model, seqs, y)
    noisy = [rec.hip_relative(ev.add_rotation_noise(r, 0.25, rng), p) for (r, p), _ in clips]
    assert clean_acc > 0.9
    assert rec.accuracy(model, noisy, y) < clean_acc
    (r, p), _ = clips[0]
    pos = kinematics.forward_kinematics(r, p)
    npos = kinematics.forward_kinematics(ev.add_rotation_noise(r, 0.25, rng), p)
    assert ev.jitter(npos) > 5 * ev.jitter(pos)
    assert ev.mean_speed(pos - pos[:, :1]) > 0 and ev.mean_speed(np.repeat(pos[:1] - pos[:1, :1], 10, 0)) == 0


def test_foot_skating():
    rot, root = _walk()
    planted = np.stack([np.zeros(40), np.full(40, sk.OFFSETS[0, 1]), np.zeros(40)], -1)
    still = np.tile([1.0, 0.0, 0.0, 0.0], (40, sk.N_JOINTS, 1))
    assert ev.foot_skating(kinematics.forward_kinematics(still, planted)) == 0.0
    sliding = kinematics.forward_kinematics(still, root)  # feet on the ground, body slides 4 m
    assert ev.foot_skating(sliding) == pytest.approx(4 / 39 * 5, rel=1e-6)
    assert ev.foot_contact(sliding) == 1.0
    assert ev.foot_contact(kinematics.forward_kinematics(still, planted + [0.0, 0.5, 0.0])) == 0.0


def test_recogniser_trains_saves_and_loads_weights_only(tmp_path):
    rot, root = _walk(20)
    seqs = [rec.hip_relative(rot, root), rec.hip_relative(rot[:12], root[:12])]
    model, meta = rec.train_recogniser(seqs, np.array([0, 1]), ["a", "b"], epochs=2, dataset="abc")
    path = rec.save(tmp_path / "r.pt", model, meta)
    raw = torch.load(path, weights_only=True)
    assert raw["meta"]["dataset_version"] == "abc"
    loaded, m2 = rec.load(path, dataset="abc")
    f1, p1 = rec.predict(model, seqs)
    f2, p2 = rec.predict(loaded, seqs)
    assert f1.shape == (2, rec.FEATURE_DIM) and np.allclose(f1, f2) and (p1 == p2).all()
    with pytest.raises(ValueError):
        rec.load(path, dataset="other")


def test_dataset_version_depends_on_shards():
    m = {"shards": [{"sha256": "a"}, {"sha256": "b"}]}
    assert rec.dataset_version(m) != rec.dataset_version({"shards": [{"sha256": "a"}]})
    assert rec.dataset_version(m) == rec.dataset_version(dict(m))


def test_verdict_follows_the_numbers():
    from animgan.model.evaluate import interval, verdict

    def cand(fd, dtw_, agree, fid_):
        return {
            k: interval([v * (1 + 0.01 * i) for i in range(5)])
            for k, v in (("feature_distance", fd), ("dtw_main", dtw_), ("agreement", agree), ("fid", fid_))
        }

    real = cand(0.0, 0.0, 1.0, 7.0)
    good = verdict({"real": real, "stc": cand(4.0, 0.15, 0.9, 20.0), "cgan": cand(15.0, 0.35, 0.2, 250.0)})
    assert good["stc_beats_cgan"] and "**STC-GAN beats C-GAN**" in good["text"]
    worse_fid = verdict({"real": real, "stc": cand(4.0, 0.15, 0.9, 300.0), "cgan": cand(15.0, 0.35, 0.2, 250.0)})
    assert not worse_fid["stc_beats_cgan"] and worse_fid["fid"] == "higher" and "does not beat" in worse_fid["text"]
    not_closer = verdict({"real": real, "stc": cand(15.0, 0.15, 0.9, 20.0), "cgan": cand(15.0, 0.35, 0.2, 250.0)})
    assert not not_closer["stc_beats_cgan"] and not not_closer["closer"]["feature_distance"]
    assert verdict({"real": real, "stc": real})["decided"] is False


def test_fid_with_fewer_samples_than_dimensions():
    """Two or three clips against 32-d features (Xia's test split): singular covariances still give
    a finite FID, 0 for a set with itself."""
    from animgan.model.evaluate import fid

    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(3, 32)), rng.normal(size=(200, 32))
    assert abs(fid(x, x)) < 1e-3
    assert np.isfinite(fid(y, x)) and fid(y, x) > fid(y, y[:100])
