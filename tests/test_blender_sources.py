"""Issue 3's check in a real animation tool: clips from the Kinect, MMM and Motive files, exported
to BVH and imported in Blender, stand upright with the limbs where the source has them."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import interp1d
from test_blender import TO_BLENDER, _need_blender, assert_blender_matches, blender_import  # noqa: F401  (_need_blender: autouse skip)

from animgan.adapters import adapter_for
from animgan.core import skeleton as sk
from animgan.formats import bvh as bvh_format
from animgan.ops import canonical_bvh, retarget
from animgan.ops import clips as clipops

pytestmark = pytest.mark.blender

SOURCES = [
    "ntu/S001C001P001R001A001.skeleton",
    "kit/00001_mmm.xml",
    "csv/optitrack_motive_gaga_example.csv",
    "bvh/dataset-1_walk_normal_001.bvh",
    "video/hybrik_taiji.mp4",
]


def _yaw_align(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The rotation about +Y that best maps src vectors onto dst vectors (N, 3)."""
    a = np.sum(src[:, 2] * dst[:, 0] - src[:, 0] * dst[:, 2])
    b = np.sum(src[:, 0] * dst[:, 0] + src[:, 2] * dst[:, 2])
    t = np.arctan2(a, b)
    return np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])


@pytest.mark.parametrize("rel", SOURCES)
def test_source_clip_in_blender(shared_data, tmp_path, rel):
    path = shared_data / rel
    if rel.startswith("video/"):
        pytest.importorskip("cv2")
        if not (shared_data.parent / "models").is_dir():
            pytest.skip("BlazePose models not present")
        # the first 8 s of tai chi: the landmarks the model saw are the source points here
        take = next(adapter_for(path).read(path, max_seconds=8.0))
    else:
        take = next(adapter_for(path).read(path))
    clip = clipops.take_to_clips(take)[0]
    f = tmp_path / "clip.bvh"
    bvh_format.write(f, canonical_bvh.clip_to_bvh(clip.rotations, clip.root_position))
    heads = assert_blender_matches(f, clip.rotations, clip.root_position)
    y_up = heads @ TO_BLENDER  # back from Blender's Z-up to Y-up (TO_BLENDER is orthogonal)
    # upright: head above hips above feet on every frame
    i = sk.INDEX
    assert (y_up[:, i["Head"], 1] > y_up[:, i["Hips"], 1]).all()
    assert (y_up[:, i["Hips"], 1] > y_up[:, [i["LeftFoot"], i["RightFoot"]], 1].max(axis=1)).all()
    # limbs where the source has them: the source's own points at the clip's instants
    names = [n for n in retarget.BODY_POINTS if n in take.points]
    stack = np.stack([clipops.fill_gaps(np.asarray(take.points[n], float), take.times) for n in names], axis=1)
    t = take.times[0] + clip.start_time + np.arange(clip.n_frames) * 0.2
    src = dict(
        zip(
            names,
            np.moveaxis(
                interp1d(take.times, stack, axis=0, bounds_error=False, fill_value=(stack[0], stack[-1]))(t), 1, 0
            ),
        )
    )
    src_vecs, dst_vecs = [], []
    for b in sk.LIMB_BONES:
        src_vecs.append(src[b.child] - src[b.parent])
        dst_vecs.append(y_up[:, i[b.child]] - y_up[:, i[b.parent]])
    s, d = np.concatenate(src_vecs), np.concatenate(dst_vecs)
    s = s @ _yaw_align(s, d).T  # undo the clip's one heading rotation
    cos = np.sum(s * d, 1) / (np.linalg.norm(s, axis=1) * np.linalg.norm(d, axis=1))
    ang = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert np.median(ang) < 10 and np.percentile(ang, 90) < 20, (np.median(ang), np.percentile(ang, 90))
