"""Takes -> canonical clips: 5 fps, <= 300 frames, split not dropped, normalised, stable ids."""

import numpy as np
import pytest

from animgan.core import skeleton as sk
from animgan.core.motion import Provenance, Take
from animgan.ops import clips, kinematics
from animgan.ops import quaternion as quat
from animgan.pipeline.sample_corpus import SampleMotion, make_motion


def _take(action="walk", seconds=10.0, fps=30.0, seed=0, yaw=0.7, shift=(3.0, 0.4, -2.0)):
    rot, root = make_motion(action, "neutral", fps, seconds, np.random.default_rng(seed))
    # put it somewhere else, facing elsewhere, to check the normalisation
    turn = quat.yaw(yaw)
    rot[:, 0] = quat.multiply(turn, rot[:, 0])
    root = root @ quat.to_matrix(turn).T + np.array(shift)
    m = SampleMotion("t", action, "neutral", "s1", fps, rot, root)
    prov = Provenance("test", "unit", "mem://t", "ab" * 32)
    return Take(points=m.points(), times=m.times, source_fps=fps, provenance=prov), m


def test_long_take_is_split_not_dropped():
    take, _ = _take(seconds=130.0)
    cs = clips.take_to_clips(take)
    assert len(cs) == 3
    assert all(c.n_frames <= 300 for c in cs)
    assert sum(c.n_frames for c in cs) == int(np.floor(take.times[-1] * 5)) + 1
    starts = [c.start_time for c in cs]
    np.testing.assert_allclose(np.diff(starts), [c.n_frames / 5.0 for c in cs[:-1]])
    assert [c.clip_index for c in cs] == [0, 1, 2] and {c.n_clips_in_take for c in cs} == {3}


def test_chunks_have_equal_length():
    assert clips.chunk_bounds(610) == [(0, 203), (203, 407), (407, 610)]
    assert clips.chunk_bounds(300) == [(0, 300)]


def test_normalised_origin_ground_and_facing():
    take, _ = _take()
    c = clips.take_to_clips(take)[0]
    np.testing.assert_allclose(c.root_position[0, [0, 2]], 0.0, atol=1e-6)
    pos = kinematics.forward_kinematics(c.rotations, c.root_position, with_end_sites=True)
    feet = pos[:, list(sk.FOOT_JOINTS), 1]
    # the floor stands the planted feet flat, never sinking an ankle or ball over 2 cm into it
    assert -clips.MAX_DIG_M - 1e-6 < feet.min() < 0.05
    fwd = quat.to_matrix(c.rotations[0, 0].astype(np.float64)) @ [0, 0, 1]
    assert abs(np.arctan2(fwd[0], fwd[2])) < 1e-5
    # walking forward along +Z after normalisation
    # (the pelvis sways a few degrees, so the heading at frame 0 is within ~10 degrees of travel)
    assert c.root_position[-1, 2] > 2.0 and abs(c.root_position[-1, 0]) < 0.2 * c.root_position[-1, 2]


def test_pose_survives_normalisation():
    """Normalising moves and turns the clip as a whole: poses relative to the hips are unchanged
    up to the heading rotation."""
    take, m = _take(action="squat", yaw=0.0, shift=(0, 0, 0))  # slow: the 2 Hz low-pass keeps it
    c = clips.take_to_clips(take)[0]
    src = kinematics.forward_kinematics(m.rotations, m.root_position)
    t5 = np.arange(c.n_frames) * 0.2
    idx = np.round(t5 * m.fps).astype(int)
    a = src[idx] - src[idx, :1]
    b = kinematics.forward_kinematics(c.rotations, c.root_position)
    b = b - b[:, :1]
    # rotate a by the heading the clip removed
    fwd = quat.to_matrix(m.rotations[0, 0]) @ [0, 0, 1]
    r = quat.to_matrix(quat.yaw(-np.arctan2(fwd[0], fwd[2])))
    assert np.abs(a @ r.T - b).max() < 0.02


def test_ids_and_splits_are_stable():
    take, _ = _take(seconds=70)
    a = [c.seq_id for c in clips.take_to_clips(take)]
    b = [c.seq_id for c in clips.take_to_clips(take)]
    assert a == b and len(set(a)) == len(a)
    assert {c.split for c in clips.take_to_clips(take)} == {clips.split_of("ab" * 32)}
    fractions = np.mean([clips.split_of(f"k{i}") == "train" for i in range(2000)])
    assert 0.75 < fractions < 0.85


def test_too_short_take_is_refused():
    take, _ = _take(seconds=0.1)
    with pytest.raises(clips.ClipError, match="too short"):
        clips.take_to_clips(take)


def test_gaps_short_filled_long_kept():
    t = np.arange(100) / 10.0
    x = np.stack([t, t, t], 1)
    x[10:13] = np.nan  # 0.3 s: filled
    x[40:60] = np.nan  # 2 s: kept
    out = clips.fill_gaps(x, t)
    assert np.isfinite(out[10:13]).all() and np.isnan(out[40:60]).all()
    np.testing.assert_allclose(out[10:13, 0], t[10:13])
