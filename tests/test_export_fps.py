"""`--fps` on the exports (issue 31, the Blender hand-off): a 5 fps clip written at 30 fps covers
the same duration, keeps every original frame, slerps the rotations between them (unit,
sign-continuous) and splines the root; the BVH and glTF files carry the new rate, and Blender
imports the 30 fps BVH at 30 fps with every frame."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp
from test_blender import TO_BLENDER, blender_import, sample_file, worst
from test_gltf import assert_fk_matches, blender_import_gltf, read_glb

from animgan import cli
from animgan.core import skeleton as sk
from animgan.formats import bvh as bvh_format
from animgan.ops import canonical_bvh
from animgan.ops.kinematics import forward_kinematics
from animgan.ops.retime import retime_clip, retimed_frame_count
from animgan.schemas.lookup import ClipMotion, clip_motion

STEP = 6  # 5 -> 30 fps: every 6th output frame is an original frame
KEPT_TOL = 1e-6
BLENDER_TOL_M = 1e-3


@pytest.fixture(scope="module")
def built(sample_corpus, tmp_path_factory) -> tuple[Path, ClipMotion]:
    """A build of one sample walk, and its first clip as the exports read it."""
    from animgan.pipeline.build import build
    from animgan.schemas import manifest as mf

    out = tmp_path_factory.mktemp("fps_build") / "ds"
    build([sample_file(sample_corpus, "walk_*.bvh")], out, progress=False, workers=1)
    sid = mf.read_table(mf.snapshot(out), columns=["seq_id"]).column("seq_id")[0].as_py()
    clip = clip_motion(out, sid)
    assert clip is not None and clip.fps == 5.0 and clip.n_frames >= 10
    return out, clip


@pytest.fixture(scope="module")
def at30(built) -> tuple[np.ndarray, np.ndarray]:
    _, clip = built
    return retime_clip(clip.rotations, clip.root_position, clip.fps, 30.0)


def _same_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|1 - |a . b||: 0 where the quaternions are one rotation (q and -q alike)."""
    return np.abs(1.0 - np.abs(np.sum(a * b, axis=-1)))


# ----------------------------------------------------------------------------------- the maths


def test_frame_count_and_duration(built, at30):
    _, clip = built
    rot, root = at30
    n = clip.n_frames
    assert len(rot) == len(root) == STEP * (n - 1) + 1
    assert rot.shape[1:] == (sk.N_JOINTS, 4) and root.shape[1:] == (3,)
    assert (len(rot) - 1) / 30.0 == pytest.approx((n - 1) / 5.0)  # the same duration
    # a rate that does not divide: round((n - 1) * 24 / 5) + 1 frames, first and last kept
    r24, p24 = retime_clip(clip.rotations, clip.root_position, 5.0, 24.0)
    assert len(r24) == len(p24) == retimed_frame_count(n, 5.0, 24.0) == round((n - 1) * 24 / 5) + 1
    np.testing.assert_allclose(p24[[0, -1]], clip.root_position[[0, -1]], atol=KEPT_TOL)
    assert _same_rotation(r24[[0, -1]], clip.rotations[[0, -1]]).max() < KEPT_TOL
    # the default rate changes nothing
    same_r, same_p = retime_clip(clip.rotations, clip.root_position, 5.0, 5.0)
    np.testing.assert_array_equal(same_r, clip.rotations)
    np.testing.assert_array_equal(same_p, clip.root_position)


def test_original_frames_are_kept_at_the_shared_instants(built, at30):
    _, clip = built
    rot, root = at30
    np.testing.assert_allclose(rot[::STEP], clip.rotations, atol=KEPT_TOL)  # the very quaternions, signs too
    np.testing.assert_allclose(root[::STEP], clip.root_position, atol=KEPT_TOL)


def test_quaternions_are_unit_and_sign_continuous(built, at30):
    _, clip = built
    rot, _ = at30
    np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-9)
    assert np.sum(rot[1:] * rot[:-1], axis=-1).min() > 0
    # an input with sign flips (q and -q are one rotation) still gives a continuous output
    flipped = clip.rotations.astype(np.float64)
    flipped[1::2, 3:9] *= -1
    out, _ = retime_clip(flipped, clip.root_position, 5.0, 30.0)
    assert np.sum(out[1:] * out[:-1], axis=-1).min() > 0
    assert _same_rotation(out, rot).max() < 1e-9


def test_midpoints_are_slerp_midpoints_and_the_root_a_cubic_spline(built, at30):
    _, clip = built
    rot, root = at30
    n = clip.n_frames
    t_in, t_mid = np.arange(n) / 5.0, (np.arange(n - 1) + 0.5) / 5.0
    for j in range(sk.N_JOINTS):  # scipy's own Slerp, one joint at a time, as the reference
        want = Slerp(t_in, Rotation.from_quat(clip.rotations[:, j], scalar_first=True))(t_mid)
        got = rot[STEP // 2 :: STEP, j]
        assert _same_rotation(got, want.as_quat(scalar_first=True)).max() < 1e-9, sk.JOINTS[j]
    want_root = CubicSpline(t_in, clip.root_position.astype(np.float64), axis=0)(np.arange(len(root)) / 30.0)
    np.testing.assert_allclose(root, want_root, atol=1e-9)
    # a spline, not straight lines between the frames: it bends where the walk's root turns
    linear = 0.5 * (clip.root_position[:-1] + clip.root_position[1:])
    assert np.abs(root[STEP // 2 :: STEP] - linear).max() > 1e-5


# ------------------------------------------------------------------------------------- the CLI


def test_cli_writes_a_30_fps_bvh(built, at30, tmp_path):
    out, clip = built
    path = tmp_path / "clip30.bvh"
    assert cli.main(["export-bvh", str(out), "--id", clip.seq_id, "-o", str(path), "--fps", "30"]) == 0
    text = path.read_text()
    assert "Frame Time: 0.0333333\n" in text and f"Frames: {len(at30[0])}\n" in text
    rot, root = canonical_bvh.bvh_to_canonical(bvh_format.parse(text))
    want = forward_kinematics(*at30, with_end_sites=True)
    err = np.linalg.norm(forward_kinematics(rot, root, with_end_sites=True) - want, axis=-1)
    assert err.max() < 1e-4, f"BVH at 30 fps off by {err.max() * 1000:.4f} mm"  # 6 decimals of degrees
    # without --fps: the data set's own rate, as before
    path5 = tmp_path / "clip5.bvh"
    assert cli.main(["export-bvh", str(out), "--id", clip.seq_id, "-o", str(path5)]) == 0
    assert f"Frames: {clip.n_frames}\nFrame Time: 0.2000000\n" in path5.read_text()


def test_cli_writes_a_30_fps_gltf_by_id_and_from_a_bvh(built, at30, tmp_path):
    out, clip = built
    n30 = len(at30[0])
    by_id = tmp_path / "by_id.glb"
    assert cli.main(["export-gltf", str(out), "--id", clip.seq_id, "-o", str(by_id), "--fps", "30"]) == 0
    np.testing.assert_allclose(read_glb(by_id)["times"], np.arange(n30) / 30.0, atol=1e-6)
    assert_fk_matches(by_id, *at30)
    # a 5 fps BVH (what `animgan generate` writes) converted at 30 fps: the same motion
    bvh5 = tmp_path / "clip5.bvh"
    assert cli.main(["export-bvh", str(out), "--id", clip.seq_id, "-o", str(bvh5)]) == 0
    by_bvh = tmp_path / "by_bvh.glb"
    assert cli.main(["export-gltf", "--bvh", str(bvh5), "-o", str(by_bvh), "--fps", "30"]) == 0
    np.testing.assert_allclose(read_glb(by_bvh)["times"], np.arange(n30) / 30.0, atol=1e-6)
    assert_fk_matches(by_bvh, *at30, tol=1e-4)  # BVH text keeps 6 decimals of degrees


def test_cli_refuses_a_rate_it_cannot_write(built, tmp_path, capsys):
    out, clip = built
    for fps in ("0", "-30", "nan", "1e9"):
        for argv in (
            ["export-bvh", str(out), "--id", clip.seq_id, "-o", str(tmp_path / "x.bvh")],
            ["export-gltf", str(out), "--id", clip.seq_id, "-o", str(tmp_path / "x.glb")],
        ):
            assert cli.main([*argv, "--fps", fps]) == 2, (argv, fps)
            assert "--fps" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------------------------- in Blender


def _need_blender() -> None:
    if shutil.which("blender") is None:
        pytest.skip("blender is not installed (apt-get install -y blender)")


@pytest.mark.blender
def test_blender_imports_the_30_fps_bvh_at_30_fps(built, at30, tmp_path):
    _need_blender()
    out, clip = built
    path = tmp_path / "clip30.bvh"
    assert cli.main(["export-bvh", str(out), "--id", clip.seq_id, "-o", str(path), "--fps", "30"]) == 0
    heads, _, meta = blender_import(path)  # update_scene_fps=True, as the README says
    n30 = len(at30[0])
    # Frame Time 0.0333333 (7 decimals) is 30.00003 fps: Blender's scene runs at fps 30 with
    # fps_base 0.999999 to make up the difference
    assert meta["render_fps"] == 30 and meta["scene_fps"] == pytest.approx(30.0, rel=1e-5)
    assert meta["file_frames"] == n30 and heads.shape == (n30, sk.N_JOINTS, 3)
    assert meta["action_frame_range"] == [1.0, float(n30)] and meta["keyframes_per_fcurve"] == [n30]
    fk = forward_kinematics(*at30) @ TO_BLENDER.T
    err = np.linalg.norm(heads - fk, axis=-1)
    assert err.max() < BLENDER_TOL_M, f"joints off by {worst(err, list(sk.JOINTS))}"


@pytest.mark.blender
def test_blender_keys_the_30_fps_gltf_on_every_frame(built, at30, tmp_path):
    _need_blender()
    out, clip = built
    glb = tmp_path / "clip30.glb"
    assert cli.main(["export-gltf", str(out), "--id", clip.seq_id, "-o", str(glb), "--fps", "30"]) == 0
    heads, meta = blender_import_gltf(glb, fps=30)  # the scene at 30 fps: a time t keys frame 30 t
    n30 = len(at30[0])
    # float32 times: 63 / 30 is keyed at frame 62.999996, a frame to 1e-5
    np.testing.assert_allclose(meta["keyed_frames"], np.arange(n30), atol=1e-4)
    got = np.stack([heads[n] for n in sk.JOINTS], axis=1)
    err = np.linalg.norm(got - forward_kinematics(*at30) @ TO_BLENDER.T, axis=-1)
    assert err.max() < BLENDER_TOL_M, f"joints off by {worst(err, list(sk.JOINTS))}"
