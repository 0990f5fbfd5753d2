"""ST-NBNN main-joint detection (pipeline/main_joints/)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation

from animgan.cli import main
from animgan.core import skeleton as sk
from animgan.core.motion import Clip, Provenance
from animgan.ops import quaternion as quat
from animgan.pipeline import main_joints as mj
from animgan.pipeline.sample_corpus import make_motion

FAST = mj.Config(n_stages=8)


def _clip(key: str, rot: np.ndarray, root: np.ndarray, label: str, take: str | None = None) -> Clip:
    sha = take or key
    prov = Provenance("synthetic", "synthetic", key, sha, label=label)
    return Clip(
        seq_id=key,
        rotations=rot.astype(np.float32),
        root_position=root.astype(np.float32),
        start_time=0.0,
        clip_index=0,
        n_clips_in_take=1,
        source_fps=5.0,
        provenance=prov,
    )


def _arm_swing_clips(side: str, n_per_class: int, seed: int) -> tuple[list[Clip], list[str]]:
    """Walks at 5 fps; in class 'swing' one upper arm also swings forward and back.  Only that
    arm differs between the classes, so its forearm and hand (the joints the upper-arm rotation
    moves) must be the main joints."""
    rng = np.random.default_rng(seed)
    clips, labels = [], []
    arm = sk.INDEX[f"{side}Arm"]
    for i in range(2 * n_per_class):
        label = "swing" if i % 2 else "still"
        rot, root = make_motion("walk", "neutral", 5.0, float(rng.uniform(5, 9)), rng)
        if label == "swing":
            t = np.arange(len(rot)) / 5.0
            ang = 50 * np.sin(2 * np.pi * rng.uniform(0.6, 0.9) * t + rng.uniform(0, 2 * np.pi))
            q = Rotation.from_euler("X", ang[:, None], degrees=True).as_quat(scalar_first=True)
            rot[:, arm] = quat.multiply(q, rot[:, arm])
        clips.append(_clip(f"{side}{seed}-{i}", rot, root, label))
        labels.append(label)
    return clips, labels


@pytest.fixture(scope="module")
def sample_shards(sample_corpus, tmp_path_factory):
    """The sample corpus's BVH files built into shards (one format is enough here)."""
    from animgan.pipeline.build import build

    out = tmp_path_factory.mktemp("mj_shards")
    build([sample_corpus / "bvh"], out, progress=False, workers=2)
    return out


@pytest.fixture(scope="module")
def sample_clips(sample_shards) -> list[Clip]:
    return mj.load_clips(sample_shards)


def _hold_out_one_take_per_label(clips: list[Clip]) -> tuple[list[Clip], list[Clip]]:
    """The sample corpus has 3 takes per action; its hash split leaves some actions with one
    training take, so hold out, per action, the take whose key sorts last."""
    takes: dict[str, set[str]] = {}
    for c in clips:
        takes.setdefault(c.provenance.label, set()).add(mj.take_key(c))
    held = {max(t) for t in takes.values()}
    return [c for c in clips if mj.take_key(c) not in held], [c for c in clips if mj.take_key(c) in held]


def test_descriptor_layout_and_stages():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(13, sk.N_JOINTS, 3))
    d = mj.snippets(p, 10)
    assert d.shape == (4, 2 * 10 * sk.N_JOINTS * 3)
    half = 10 * sk.N_JOINTS * 3
    np.testing.assert_allclose(np.linalg.norm(d[:, :half], axis=1), 1, rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(d[:, half:], axis=1), 1, rtol=1e-5)
    # part A of the snippet starting at frame 2 = frames 2..11, frame-major, L2-normalised
    a = p[2:12].reshape(-1)
    np.testing.assert_allclose(d[2, :half], a / np.linalg.norm(a), rtol=1e-5, atol=1e-6)
    # part B: differences, the clip's last frame has none
    vel = np.diff(p, axis=0, append=p[-1:]).reshape(13, -1)
    b = vel[3:13].reshape(-1)
    np.testing.assert_allclose(d[3, half:], b / np.linalg.norm(b), rtol=1e-5, atol=1e-6)
    assert (mj.joint_of_dim(10)[half + 3 * 4 : half + 3 * 5] == 4).all()
    np.testing.assert_array_equal(mj.stage_starts(40, 10, 15), np.floor(np.arange(15) * 30 / 14))
    # clips shorter than L: the last frame is held, one snippet, stages all start at 0
    short = mj.snippets(p[:4], 10)
    assert short.shape[0] == 1 and np.isfinite(short).all()
    np.testing.assert_array_equal(mj.stage_starts(4, 10, 15), np.zeros(15))


def test_leave_one_take_out_excludes_own_take():
    rng = np.random.default_rng(3)
    rot, root = make_motion("wave", "neutral", 5.0, 6.0, rng)
    rot2, root2 = make_motion("wave", "neutral", 5.0, 6.0, rng)
    same_take = [
        _clip("a", rot, root, "wave", take="t1"),
        _clip("b", rot, root, "wave", take="t1"),
        _clip("c", rot2, root2, "wave", take="t2"),
    ]
    pos = [mj.hips_relative_positions(c) for c in same_take]
    refs = np.concatenate([mj.snippets(p, 10) for p in pos])
    n_ref = [len(mj.snippets(p, 10)) for p in pos]
    stages = mj.stage_snippets(pos, FAST)
    groups = np.array([0, 0, 1])
    ref_group = np.repeat(groups, n_ref)
    nn = mj.stage_neighbours(refs, np.zeros(len(refs), np.int32), ref_group, stages, groups, 1)
    assert (ref_group[nn[:2]] == 1).all() and (ref_group[nn[2]] == 0).all()
    d = mj.stage_distances(stages, refs, nn)
    assert (d[:2] > 0).all()  # the identical clip "b" was not used for "a"
    # as separate takes, "a" and "b" find each other at distance 0
    groups = np.array([0, 1, 2])
    nn = mj.stage_neighbours(refs, np.zeros(len(refs), np.int32), np.repeat(groups, n_ref), stages, groups, 1)
    assert np.allclose(mj.stage_distances(stages, refs, nn)[:2], 0, atol=1e-10)


@pytest.mark.parametrize("side", ["Right", "Left"])
def test_weights_pick_the_arm_that_differs(side):
    train, y = _arm_swing_clips(side, 12, seed=1)
    test, y_test = _arm_swing_clips(side, 5, seed=2)
    model = mj.fit(train, y)
    pred, weights, sets = mj.predict(model, test, top_k=2)
    assert np.mean(np.array(pred) == np.array(y_test)) >= 0.9
    hand, forearm = sk.INDEX[f"{side}Hand"], sk.INDEX[f"{side}ForeArm"]
    for w in model.joint_weights:
        names = [sk.JOINTS[j] for j in mj.main_joint_set(w, 5)]
        assert mj.main_joint_set(w, 1) == (hand,), names
        assert w[hand] + w[forearm] > 0.6, names
    # the class without the swing is told apart by that arm alone
    still = model.joint_weights[list(model.classes).index("still")]
    assert set(mj.main_joint_set(still, 2)) == {hand, forearm}
    assert all(s[0] == hand for s in sets)
    np.testing.assert_allclose(weights.sum(axis=1), 1)


def test_sample_corpus_fit_predict_above_chance(sample_clips):
    train, held = _hold_out_one_take_per_label(sample_clips)
    labels = sorted({c.provenance.label for c in sample_clips})
    assert len(labels) == 6 and len(held) >= 6
    model = mj.fit(train, [c.provenance.label for c in train], FAST, groups=[mj.take_key(c) for c in train])
    pred, weights, sets = mj.predict(model, held)
    truth = np.array([c.provenance.label for c in held])
    acc = float(np.mean(np.array(pred) == truth))
    assert acc > 1 / len(labels) + 0.3, (acc, list(zip(pred, truth)))
    assert weights.shape == (len(held), sk.N_JOINTS)
    assert (weights >= 0).all() and np.allclose(weights.sum(axis=1), 1) and (weights[:, 0] == 0).all()
    assert all(len(s) == model.config.top_k and len(set(s)) == len(s) for s in sets)
    # threshold selection: every joint at or above it, strongest first
    s = mj.main_joint_set(weights[0], threshold=0.1)
    assert all(weights[0][j] >= 0.1 for j in s) and list(s) == sorted(s, key=lambda j: -weights[0][j])
    assert (model.v >= -1e-9).all() and np.allclose(model.v.sum(axis=1), model.config.n_stages)
    table = mj.main_joints_table(held, pred, weights, sets)
    assert table.num_rows == len(held) and table.column("main_joint_names").to_pylist()[0][0] in sk.JOINTS


def test_save_load_round_trip_without_pickle(tmp_path):
    train, y = _arm_swing_clips("Right", 4, seed=5)
    model = mj.fit(train, y, replace(FAST, top_k=3))
    path = tmp_path / "model.npz"
    model.save(path)
    with np.load(path, allow_pickle=False) as z:  # no object arrays anywhere in the file
        assert all(z[k].dtype != object for k in z.files)
    back = mj.Model.load(path)
    assert back.config == model.config
    for name in ("classes", "refs", "ref_class", "u", "v", "b", "joint_weights"):
        np.testing.assert_array_equal(getattr(back, name), getattr(model, name))
    p1, w1, s1 = mj.predict(model, train)
    p2, w2, s2 = mj.predict(back, train)
    assert p1 == p2 and s1 == s2 and np.array_equal(w1, w2)


def test_deterministic():
    train, y = _arm_swing_clips("Left", 4, seed=7)
    a, b = mj.fit(train, y, FAST), mj.fit(train, y, FAST)
    for name in ("refs", "u", "v", "b", "joint_weights"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_fit_rejects_bad_input():
    train, y = _arm_swing_clips("Left", 2, seed=8)
    with pytest.raises(ValueError, match="two classes"):
        mj.fit(train, ["still"] * len(train), FAST)
    with pytest.raises(ValueError, match="one take"):  # every 'swing' clip in one take
        mj.fit(train, y, FAST, groups=[lb if lb == "swing" else str(i) for i, lb in enumerate(y)])
    with pytest.raises(ValueError, match="label field"):
        mj.evaluate(train, "colour")


def test_evaluate_and_cli(sample_clips, sample_shards, tmp_path, capsys):
    r = mj.evaluate(sample_clips, "label", FAST, eval_splits=("val", "test"))
    assert {"acc_stnbnn", "acc_nbnn", "acc_1nn", "main_joints_per_class"} <= r.keys()
    assert r["n_eval"] > 0 and all(0 <= r[k] <= 1 for k in ("acc_stnbnn", "acc_nbnn", "acc_1nn"))
    assert set(r["main_joints_per_class"]) == set(r["classes"])
    model, out = tmp_path / "m.npz", tmp_path / "mj.parquet"
    rc = main(
        [
            "main-joints",
            "--shards",
            str(sample_shards),
            "--label-field",
            "label",
            "--stages",
            "8",
            "--eval-splits",
            "val,test",
            "--model",
            str(model),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    assert '"acc_stnbnn"' in capsys.readouterr().out
    table = pq.read_table(out)
    assert table.num_rows == len(sample_clips)
    assert set(table.column("predicted").to_pylist()) <= set(mj.Model.load(model).classes)


@pytest.mark.filterwarnings("ignore:delta_grad == 0.0")
def test_temporal_qp_reaches_the_constrained_optimum():
    """The v-step (learn_weightT.m's CVX problem, solved with SLSQP) against an independent solver."""
    from scipy.optimize import minimize

    from animgan.pipeline.main_joints.model import _qp_v

    rng = np.random.default_rng(4)
    x = rng.normal(size=(60, 6))
    y = np.where(x[:, 0] + 0.5 * x[:, 3] + rng.normal(0, 0.3, 60) > 0, 1, -1)
    cfg = mj.Config()
    v, b = _qp_v(x, y, cfg)
    assert (v >= 0).all() and np.isclose(v.sum(), 6)
    ci = np.where(y > 0, cfg.pos_weight, 1.0)

    def obj(z):
        return 0.5 * z[:-1] @ z[:-1] + ci @ np.maximum(0, 1 - y * (x @ z[:-1] + z[-1])) ** 2

    ref = minimize(
        obj,
        np.r_[np.ones(6), 0.0],
        method="trust-constr",
        bounds=[(0, None)] * 6 + [(None, None)],
        constraints=[{"type": "eq", "fun": lambda z: z[:-1].sum() - 6}],
        options={"maxiter": 5000},
    )
    assert obj(np.r_[v, b]) <= ref.fun + 1e-4 * max(1.0, abs(ref.fun))
    assert obj(np.r_[v, b]) < obj(np.r_[np.ones(6), 0.0])
