"""Augmentation operators (mutate, crossover, halve, mirror) and the cluster-driven stage."""

from dataclasses import replace

import numpy as np
import pytest

from animgan.core import skeleton as sk
from animgan.ops import augment as aug
from animgan.ops import kinematics
from animgan.ops import quaternion as quat
from animgan.pipeline import rows
from animgan.pipeline.augment import (
    OPERATORS,
    AugmentOptions,
    apply_operator,
    augment,
    augment_table,
    clip_features,
    normalised_entropy,
)
from animgan.pipeline.derived import swap_sides
from animgan.schemas.shards import check_positions, validate_table

_W = np.random.default_rng(1234).standard_normal((sk.N_JOINTS * 4, 20))


def stand_in_embed(rotations: np.ndarray) -> np.ndarray:
    """Test-only pose embedding: a fixed random projection of the flattened quaternions."""
    return np.tanh(np.asarray(rotations, np.float64).reshape(len(rotations), -1) @ _W)


def by_label(clips, label, split=None):
    return [
        c for c in clips if c.provenance.label == label and c.kind == "real" and (split is None or c.split == split)
    ]


def same_rotation(a, b, atol=1e-5):
    """Equal as rotations (q and -q are the same)."""
    return np.abs(np.abs(np.sum(np.asarray(a, np.float64) * b, axis=-1)) - 1).max() < atol


def assert_unit_continuous(rot):
    assert np.abs(np.linalg.norm(rot, axis=-1) - 1).max() < 1e-5
    assert (np.sum(rot[1:] * rot[:-1], axis=-1) >= 0).all()


def relative_rotvec(a, b):
    """Rotation vectors of conj(a) * b: what was composed onto a to give b."""
    q = quat.multiply(a * np.array([1, -1, -1, -1]), b)
    return aug._as_rotvec(quat.normalize(q))


# ---- operators --------------------------------------------------------------------------------


def test_mutate_small_smooth_noise(corpus):
    c = by_label(corpus, "walk")[1]
    out = aug.mutate(c.rotations, np.random.default_rng(0), sigma_deg=5.0, smooth_frames=2.0)
    assert out.shape == c.rotations.shape and out.dtype == np.float32
    assert_unit_continuous(out)
    assert same_rotation(out[:, 0], c.rotations[:, 0])  # root orientation kept
    noise = relative_rotvec(c.rotations[:, 1:], out[:, 1:])
    std = np.degrees(noise.std())
    assert 3.0 < std < 7.0  # about sigma per component
    # temporally smooth: frame-to-frame change far below white noise's sqrt(2) * sigma
    assert np.degrees(np.diff(noise, axis=0).std()) < 0.5 * np.sqrt(2) * std
    white = aug.mutate(c.rotations, np.random.default_rng(0), sigma_deg=5.0, smooth_frames=0.0)
    w = relative_rotvec(c.rotations[:, 1:], white[:, 1:])
    assert np.diff(w, axis=0).std() > 2 * np.diff(noise, axis=0).std()


def test_crossover_keeps_each_half_exactly(corpus):
    a, b = by_label(corpus, "wave")[0], by_label(corpus, "walk")[0]  # 188 and 57 frames
    assert a.n_frames != b.n_frames
    rot, root = aug.crossover(a.rotations, a.root_position, b.rotations, b.root_position, start_a=40, start_b=5)
    n = min(a.n_frames - 40, b.n_frames - 5)
    assert rot.shape == (n, sk.N_JOINTS, 4) and root.shape == (n, 3)
    up, lo = list(sk.UPPER_BODY), list(sk.LOWER_BODY)
    assert sorted(up + lo) == list(range(sk.N_JOINTS))
    np.testing.assert_array_equal(rot[:, up], a.rotations[40 : 40 + n, up])
    np.testing.assert_array_equal(rot[:, lo], b.rotations[5 : 5 + n, lo])
    np.testing.assert_array_equal(root, b.root_position[5 : 5 + n])
    assert_unit_continuous(rot)
    # so the legs stand exactly where the lower-body parent's legs stood
    p = kinematics.forward_kinematics(rot, root)
    pb = kinematics.forward_kinematics(b.rotations[5 : 5 + n], b.root_position[5 : 5 + n])
    np.testing.assert_allclose(p[:, lo], pb[:, lo], atol=1e-6)
    with pytest.raises(ValueError):
        aug.crossover(a.rotations, a.root_position, b.rotations, b.root_position, start_b=b.n_frames)


def test_halve_is_halfway_from_rest(corpus):
    c = by_label(corpus, "squat")[0]
    out = aug.halve(c.rotations)
    assert_unit_continuous(out)
    assert same_rotation(out[:, 0], c.rotations[:, 0])  # root orientation kept
    full, half = aug._as_rotvec(c.rotations[:, 1:].astype(np.float64)), aug._as_rotvec(out[:, 1:].astype(np.float64))
    np.testing.assert_allclose(half, 0.5 * full, atol=1e-5)  # same axis, half the angle
    assert np.abs(full).max() > 0.5  # the squat really bends
    rest = np.tile([1.0, 0, 0, 0], (3, sk.N_JOINTS, 1))
    np.testing.assert_allclose(aug.halve(rest), rest)


def test_mirror_reflects_forward_kinematics(corpus):
    c = by_label(corpus, "wave")[0]  # one arm waves: not symmetric
    rot, root = aug.mirror(c.rotations, c.root_position)
    assert_unit_continuous(rot)
    p = kinematics.forward_kinematics(c.rotations, c.root_position)
    pm = kinematics.forward_kinematics(rot, root)
    np.testing.assert_allclose(pm, aug.mirror_positions(p), atol=1e-5)
    assert np.abs(pm - p).max() > 0.1  # it really changed
    rot2, root2 = aug.mirror(rot, root)
    np.testing.assert_array_equal(rot2, c.rotations)
    np.testing.assert_array_equal(root2, c.root_position)


def test_normalised_entropy():
    assert normalised_entropy(np.array([5, 5, 5, 5])) == pytest.approx(1.0)
    assert normalised_entropy(np.array([20, 0, 0, 0])) == pytest.approx(0.0)
    assert 0.5 < normalised_entropy(np.array([10, 5, 3, 1])) < 0.95


def test_swap_sides_in_labels():
    assert swap_sides("raise Left hand, then RIGHT leg; left") == "raise Right hand, then LEFT leg; right"
    assert swap_sides("walk-turn-left") == "walk-turn-right" and swap_sides("left_hand") == "right_hand"
    assert swap_sides("a bright, leftover") == "a bright, leftover"
    assert swap_sides(None) is None and swap_sides("walk") == "walk"


# ---- the stage --------------------------------------------------------------------------------

OPTS = AugmentOptions(k0=2, k_step=2, k_max=6, max_ratio=1.0, n_init=2)


@pytest.fixture(scope="module")
def augmented(corpus):
    return augment(corpus, stand_in_embed, seed=7, options=OPTS)


def test_augment_is_deterministic(corpus, augmented):
    new, report = augmented
    again, report2 = augment(corpus, stand_in_embed, seed=7, options=OPTS)
    assert [c.seq_id for c in again] == [c.seq_id for c in new] and report2 == report
    for x, y in zip(new, again):
        np.testing.assert_array_equal(x.rotations, y.rotations)
        np.testing.assert_array_equal(x.root_position, y.root_position)
    other, _ = augment(corpus, stand_in_embed, seed=8, options=OPTS)
    assert [c.seq_id for c in other] != [c.seq_id for c in new]


def test_augmented_clips_come_from_train_only(corpus, augmented):
    new, report = augmented
    real_train = {c.seq_id: c for c in corpus if c.split == "train"}
    assert any(c.split != "train" for c in corpus)  # there is something to leak
    assert len(new) == report["n_augmented"] == report["budget"] == len(real_train)
    assert {c.operator for c in new} == set(OPERATORS)
    ids = {c.seq_id for c in corpus}
    for c in new:
        assert c.kind == "augmented" and c.split == "train" and c.seq_id not in ids
        assert c.derived_from and all(p in real_train for p in c.derived_from), c.derived_from
        assert len(c.derived_from) == (2 if c.operator == "crossover" else 1)
        first = real_train[c.derived_from[0]]
        assert c.provenance.meta["augmented_from"] == c.derived_from
        label = first.provenance.label
        assert c.provenance.label == (swap_sides(label) if c.operator == "mirror" else label)
        assert c.provenance.source_sha256 == first.provenance.source_sha256
    assert len({c.seq_id for c in new}) == len(new)
    # the deterministic operators are never applied twice to one parent (no duplicate clips)
    once = [(c.operator, c.derived_from[0]) for c in new if c.operator in ("halve", "mirror")]
    assert len(once) == len(set(once))


def test_augmented_clips_pass_the_contract(corpus, augmented):
    new, _ = augmented
    table = rows.clips_to_table(corpus + new)
    assert validate_table(table) == [] and check_positions(table) == []
    for c in new:
        assert_unit_continuous(c.rotations)
        assert c.rotations.dtype == np.float32 and 1 <= c.n_frames <= 300


def test_crossover_children_keep_parent_halves(corpus):
    new, _ = augment(corpus, stand_in_embed, seed=3, options=replace(OPTS, operators=("crossover",), max_ratio=0.5))
    assert new and {c.operator for c in new} == {"crossover"}
    real = {c.seq_id: c for c in corpus}
    for c in new:
        lower, upper = (real[p] for p in c.derived_from)
        info = c.provenance.meta["augmented"]
        assert info["lower_body_from"] == lower.seq_id and info["upper_body_from"] == upper.seq_id
        lo, up, n = info["lower_body_start_frame"], info["upper_body_start_frame"], c.n_frames
        assert n == min(lower.n_frames, upper.n_frames)
        # local rotations below the root survive re-normalisation (only the root yaw may turn)
        assert same_rotation(
            c.rotations[:, list(sk.LOWER_BODY[1:])], lower.rotations[lo : lo + n, list(sk.LOWER_BODY[1:])]
        )
        assert same_rotation(c.rotations[:, list(sk.UPPER_BODY)], upper.rotations[up : up + n, list(sk.UPPER_BODY)])
        assert c.provenance.label == lower.provenance.label and c.provenance.text == []
        assert c.provenance.meta["label_from"] == lower.seq_id  # the row says whose label it is
        assert ("mixed-labels" in c.provenance.tags) == (lower.provenance.label != upper.provenance.label)
    a, b = next((x, y) for x in corpus for y in corpus if x.provenance.label != y.provenance.label)
    child = apply_operator("crossover", a, b, np.random.default_rng(0), OPTS, "t")
    assert "mixed-labels" in child.provenance.tags and child.provenance.meta["label_from"] == a.seq_id
    assert child.provenance.label == a.provenance.label


def test_balance_report_improves_on_one_clustering(corpus, augmented):
    new, report = augmented
    before, after = report["sizes_before"], report["sizes_after"]
    assert len(before) == len(after) == report["k"] == OPTS.k_max
    assert sum(before) == report["n_real_train"] and sum(after) == report["n_real_train"] + len(new)
    assert all(a >= b for a, b in zip(after, before))
    assert report["entropy_after"] > report["entropy_before"]
    assert report["min_max_ratio_after"] > report["min_max_ratio_before"]
    assert report["entropy_before"] == round(normalised_entropy(np.array(before)), 4)
    rf = report["real_fit"]  # clusters of the real clips: none is empty
    assert min(rf["sizes_before"]) >= 1 and sum(rf["sizes_after"]) == sum(after)
    assert rf["entropy_after"] > rf["entropy_before"]
    ks = [r["k"] for r in report["rounds"]]
    assert ks == sorted(ks) and ks[0] == OPTS.k0 and len(set(ks)) > 1  # k grows round by round
    assert sum(report["operators"].values()) == len(new)


def test_budget_and_embedding_checks(corpus):
    new, report = augment(corpus, stand_in_embed, seed=0, options=replace(OPTS, max_new=3))
    assert len(new) == 3 == report["n_augmented"]
    with pytest.raises(ValueError, match="embed returned"):
        clip_features(corpus[:2], lambda r: np.zeros((3, 20)))
    with pytest.raises(ValueError, match="unknown"):
        augment(corpus, stand_in_embed, 0, replace(OPTS, operators=("smear",)))


def test_augment_table_appends_valid_rows(corpus):
    table = rows.clips_to_table(corpus)
    out, report = augment_table(table, stand_in_embed, seed=1, options=replace(OPTS, max_new=4))
    assert out.num_rows == table.num_rows + 4 and validate_table(out) == []
    assert out.column("kind").to_pylist().count("augmented") == 4 == report["n_augmented"]


def test_clip_features_do_not_depend_on_batching(corpus):
    whole = clip_features(corpus, stand_in_embed)
    assert whole.shape == (len(corpus), 40)
    np.testing.assert_allclose(clip_features(corpus, stand_in_embed, batch_frames=100), whole, atol=1e-6)
    c = corpus[0]
    codes = stand_in_embed(c.rotations)
    np.testing.assert_allclose(whole[0], np.concatenate([codes.mean(0), codes.std(0)]), atol=1e-6)


def test_cluster_count_grows_to_a_size_dependent_cap():
    from animgan.pipeline.augment import _k_schedule, k_max_for

    assert k_max_for(81, AugmentOptions()) == 6 and k_max_for(20_000, AugmentOptions()) == 64
    assert k_max_for(10, AugmentOptions(k_max=3)) == 3
    assert _k_schedule(4, 11, 2) == [4, 6, 8, 10, 11] and _k_schedule(4, 3, 2) == [3]
