"""Synthetic hard negatives: the operators make measurably implausible motion, the stage keeps
splits and the contract, and the training pool never contains a negative."""

from dataclasses import replace

import numpy as np
import pytest

from animgan.core import skeleton as sk
from animgan.ops import augment as aug
from animgan.ops import kinematics
from animgan.pipeline import rows
from animgan.pipeline.negatives import (
    OPERATORS,
    NegativeOptions,
    negative_pool,
    negatives,
    negatives_table,
    training_pool,
)
from animgan.schemas.shards import check_positions, validate_table


def legs(clips):
    return [c for c in clips if c.provenance.label in ("walk", "run", "squat", "jump")]


def knee_bend(rot):
    """Per knee and frame: the shank in its thigh's frame -> (forward component z, bend angle deg).
    A human knee folds backwards: a bent knee has the foot behind the thigh line (z < 0)."""
    rot = np.asarray(rot, np.float64)
    g = kinematics.global_rotations(rot)
    p = kinematics.forward_kinematics(rot, np.zeros((len(rot), 3)))
    zs, angles = [], []
    for side in ("Left", "Right"):
        u, k, f = (sk.INDEX[side + n] for n in ("UpLeg", "Leg", "Foot"))
        shank = np.einsum("tji,tj->ti", g[:, u], p[:, f] - p[:, k])
        zs.append(shank[:, 2])
        angles.append(np.degrees(np.arccos(np.clip(-shank[:, 1] / np.linalg.norm(shank, axis=1), -1, 1))))
    return np.concatenate(zs), np.concatenate(angles)


def jerk(rot, fps=5.0):
    """Mean magnitude of the third time derivative of the joint positions relative to the root
    (m/s^3): the body's own jitter, not the root's (a jump's root is jerky anyway)."""
    p = kinematics.forward_kinematics(rot, np.zeros((len(rot), 3)))
    return float(np.linalg.norm(np.diff(p, n=3, axis=0), axis=-1).mean() * fps**3)


# ---- operators --------------------------------------------------------------------------------


def test_reverse_rotation_flips_axis_keeps_angle(corpus):
    c = legs(corpus)[0]
    out = aug.reverse_rotation(c.rotations)
    np.testing.assert_array_equal(aug.reverse_rotation(out), c.rotations)  # an involution
    np.testing.assert_array_equal(out[:, 0], c.rotations[:, 0])  # root kept
    full, rev = aug._as_rotvec(c.rotations[:, 1:].astype(np.float64)), aug._as_rotvec(out[:, 1:].astype(np.float64))
    np.testing.assert_allclose(rev, -full, atol=1e-5)  # same angle, opposite axis
    assert (np.sum(out[1:] * out[:-1], axis=-1) >= 0).all()
    only_knee = aug.reverse_rotation(c.rotations, joints=(sk.INDEX["LeftLeg"],))
    changed = np.flatnonzero(np.any(only_knee != c.rotations, axis=(0, 2)))
    assert list(changed) == [sk.INDEX["LeftLeg"]]


def test_reversed_knees_bend_the_wrong_way(corpus):
    for c in legs(corpus):
        z, a = knee_bend(c.rotations)
        zr, ar = knee_bend(aug.reverse_rotation(c.rotations))
        bent, bent_r = a > 15, ar > 15
        assert bent.sum() >= 10, c.provenance.label
        assert (z[bent] < 0).mean() > 0.95  # real: knees fold backwards
        assert (zr[bent_r] > 0).mean() > 0.95  # reversed: forwards


def test_large_noise_is_jerky(corpus):
    real = [c for c in corpus if c.kind == "real"]
    worst_real = max(jerk(c.rotations) for c in real)  # a 5 fps energetic run is jerky already
    for c in real:
        out = aug.large_noise(c.rotations, np.random.default_rng(0), sigma_deg=60.0)
        assert np.abs(np.linalg.norm(out, axis=-1) - 1).max() < 1e-5
        assert (np.sum(out[1:] * out[:-1], axis=-1) >= 0).all()
        assert jerk(out) > 2 * worst_real  # beyond any real clip
        small = aug.mutate(c.rotations, np.random.default_rng(0), sigma_deg=5.0)
        assert jerk(small) < worst_real  # the augmentation noise is not


@pytest.mark.parametrize("n", [5, 6, 57])
def test_bounce_is_symmetric_about_its_middle(corpus, n):
    c = next(c for c in legs(corpus) if c.n_frames >= n)
    rot, root = aug.bounce(c.rotations[:n], c.root_position[:n])
    m = (n + 1) // 2 - 1
    assert len(rot) == 2 * m + 1 == len(root)
    np.testing.assert_array_equal(rot, rot[::-1])
    np.testing.assert_array_equal(root, root[::-1])
    np.testing.assert_array_equal(rot[: m + 1], c.rotations[: m + 1])  # plays to the middle
    v = np.diff(root, axis=0)
    np.testing.assert_allclose(v[m:], -v[:m][::-1])  # then goes back


# ---- the stage --------------------------------------------------------------------------------


def test_negatives_stage(corpus):
    neg = negatives(corpus, seed=5, fraction=0.5)
    sources = {c.seq_id: c for c in corpus if c.kind == "real" and c.split in ("train", "val")}
    assert len(neg) == round(0.5 * len(sources)) and {c.operator for c in neg} == set(OPERATORS)
    for c in neg:
        parent = sources[c.derived_from[0]]  # never from test
        assert c.kind == "negative" and c.split == parent.split and len(c.derived_from) == 1
        assert c.provenance.meta["negative_of"] == c.derived_from and c.provenance.label == parent.provenance.label
    assert {c.split for c in neg} <= {"train", "val"}
    assert {c.split for c in negatives(corpus, seed=5, fraction=1.0)} == {"train", "val"}  # val's clips too
    table = rows.clips_to_table(corpus + neg)
    assert validate_table(table) == [] and check_positions(table) == []
    again = negatives(corpus, seed=5, fraction=0.5)
    assert [c.seq_id for c in again] == [c.seq_id for c in neg]
    assert all(np.array_equal(a.rotations, b.rotations) for a, b in zip(again, neg))
    assert len(negatives(corpus, seed=5, count=40)) == 40  # more than the pool
    assert negatives(corpus, 0, options=NegativeOptions(splits=("nope",))) == []
    with pytest.raises(ValueError, match="unknown"):
        negatives(corpus, 0, options=NegativeOptions(operators=("smear",)))


def test_bounce_skips_too_short_clips(corpus):
    short = [replace(c, rotations=c.rotations[:3], root_position=c.root_position[:3]) for c in corpus[:4]]
    for c in short:
        c.split = "train"
    neg = negatives(short, 0, count=8, options=NegativeOptions(operators=("bounce", "large_noise")))
    assert len(neg) == 8 and {c.operator for c in neg} == {"large_noise"}


def test_training_pool_never_holds_negatives(corpus):
    from animgan.pipeline.augment import AugmentOptions, augment

    w = np.random.default_rng(0).standard_normal((84, 20))
    new, _ = augment(corpus, lambda r: r.reshape(len(r), -1) @ w, 0, AugmentOptions(k0=2, k_max=4, max_new=4, n_init=1))
    neg = negatives(corpus, seed=1, fraction=1.0)
    everything = corpus + new + neg
    table = negatives_table(rows.clips_to_table(corpus + new), seed=1, options=NegativeOptions(fraction=1.0))
    assert table.num_rows == len(everything) and validate_table(table) == []
    for pool in (training_pool(everything), training_pool(table).to_pylist()):
        kinds = [c.kind if hasattr(c, "kind") else c["kind"] for c in pool]
        splits = {c.split if hasattr(c, "split") else c["split"] for c in pool}
        assert "negative" not in kinds and splits == {"train"}
        assert kinds.count("augmented") == 4
        assert kinds.count("real") == sum(c.kind == "real" and c.split == "train" for c in corpus)
    assert {c.kind for c in training_pool(everything, split=None)} == {"real", "augmented"}
    assert {c.split for c in training_pool(everything, split="val")} == {"val"}
    negs = negative_pool(table, split="train")
    assert set(negs.column("kind").to_pylist()) == {"negative"}
    assert negs.num_rows == sum(c.kind == "negative" and c.split == "train" for c in neg)
