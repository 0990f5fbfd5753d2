"""Generator -> file -> adapter -> canonical clip recovers the generated motion, on every rig
variant the sample corpus writes (names, Euler orders, units, Z-up, 6-channel joints)."""

import numpy as np
import pytest

from animgan.adapters import bvh
from animgan.core import skeleton as sk
from animgan.formats import bvh as bvh_format
from animgan.ops import clips, kinematics
from animgan.ops.fidelity import bone_direction_errors
from animgan.pipeline.sample_corpus import make_motion
from animgan.pipeline.samples import bvh as bvh_samples


@pytest.mark.parametrize("rig", sorted(bvh_samples.SAMPLE_RIGS))
@pytest.mark.parametrize("action", ["squat", "walk", "turn"])
def test_rig_round_trip(rig, action, tmp_path):
    rot, root = make_motion(action, "neutral", 60.0, 8.0, np.random.default_rng(5))
    f = tmp_path / f"{action}_{rig}.bvh"
    bvh_format.write(f, bvh_samples.rig_bvh(rot, root, 60.0, rig))
    take = next(bvh.read_takes(f))
    meta = take.provenance.meta
    assert meta["up_axis"] == bvh_samples.SAMPLE_RIGS[rig][3]
    assert meta["unit"] == bvh_samples.SAMPLE_RIGS[rig][2]
    err = np.concatenate(list(bone_direction_errors(take).values()))
    assert np.median(err) < 2.0 and np.percentile(err, 90) < 8.0
    # recovered world pose (hips-relative) equals the generated one at the 5 fps instants
    c = clips.take_to_clips(take)[0]
    t5 = np.arange(c.n_frames) * 0.2
    src = kinematics.forward_kinematics(rot, root)[np.round(t5 * 60).astype(int)]
    got = kinematics.forward_kinematics(c.rotations, c.root_position)
    limb = [sk.INDEX[n] for n in ("LeftHand", "RightHand", "LeftFoot", "RightFoot", "Head")]
    d_src = np.linalg.norm(src[:, limb] - src[:, :1], axis=-1)
    d_got = np.linalg.norm(got[:, limb] - got[:, :1], axis=-1)
    tol = 0.02 if action != "walk" else 0.08  # the anti-alias filter smooths the quick walk
    assert np.abs(d_src - d_got).max() < tol


def test_sample_files_carry_labels(sample_corpus):
    f = sorted((sample_corpus / "bvh").glob("wave_*.bvh"))[0]
    p = next(bvh.read_takes(f)).provenance
    assert p.label == "wave" and p.style in ("neutral", "energetic", "tired") and p.dataset == "animgan-sample"
