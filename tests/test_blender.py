"""Exported BVH files import correctly in Blender (Debian's `blender`, run headless).

Each test writes a clip with `animgan.adapters.bvh.clip_to_bvh`, imports it with Blender's own
BVH importer (tests/blender_import.py, once per file, every frame in one run) and compares the
pose-bone world positions with animgan's forward kinematics seen in Blender's axes.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from animgan import cli
from animgan.adapters import bvh
from animgan.core import skeleton as sk
from animgan.core.motion import Clip
from animgan.formats import bvh as bvh_format
from animgan.ops import canonical_bvh
from animgan.ops.clips import take_to_clips
from animgan.ops.kinematics import forward_kinematics

pytestmark = pytest.mark.blender

BLENDER = shutil.which("blender")
SCRIPT = Path(__file__).with_name("blender_import.py")
TOL_M = 1e-3  # measured error is ~1e-5 m (6-decimal text, float32 in Blender)
BLENDER_TIMEOUT_S = 120

# Blender's importer defaults axis_forward='-Z', axis_up='Y': file -Z -> Blender +Y and file
# +Y -> Blender +Z, so file +X stays +X.  Row-vector form: p_blender = p_file @ TO_BLENDER.T
TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

# pose-bone tails of the End Site bones are the End Site positions
END_SITE_BONES = [sk.JOINTS[j] for j in sk.END_SITES]


@pytest.fixture(autouse=True)
def _need_blender():
    if BLENDER is None:
        pytest.skip("blender is not installed (apt-get install -y blender)")


def _run_blender(path: Path) -> tuple[dict, dict, dict]:
    """Import `path` in Blender: pose-bone heads and tails per frame by bone name, and the meta."""
    out = path.with_suffix(".heads.json")
    tails = path.with_suffix(".tails.json")
    meta = path.with_suffix(".meta.json")
    blender = shutil.which("blender")  # at call time: other modules' tests call this too
    assert blender, "blender is not installed"
    cmd = [
        blender,
        "-b",
        "--factory-startup",
        "--python-exit-code",
        "1",
        "--python",
        str(SCRIPT),
        "--",
        str(path),
        str(out),
        "--tails",
        str(tails),
        "--meta",
        str(meta),
    ]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=BLENDER_TIMEOUT_S)
    assert r.returncode == 0 and out.is_file(), (
        f"blender failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    )
    return json.loads(out.read_text()), json.loads(tails.read_text()), json.loads(meta.read_text())


def blender_import_any(path: Path) -> dict[str, np.ndarray]:
    """Blender's joint heads (T, 3) by bone name, for a BVH on any rig."""
    h, _, _ = _run_blender(path)
    return {k: np.asarray(v, dtype=np.float64) for k, v in h.items()}


def blender_import(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Blender's view of a BVH: joint heads (T, 21, 3), End Site tails (T, 5, 3), import meta."""
    h, t, meta_d = _run_blender(path)
    missing = [n for n in sk.JOINTS if n not in h]
    assert not missing, f"Blender armature lacks bones {missing}; has {sorted(h)}"
    heads = np.stack([np.asarray(h[n], dtype=np.float64) for n in sk.JOINTS], axis=1)
    ends = np.stack([np.asarray(t[n], dtype=np.float64) for n in END_SITE_BONES], axis=1)
    return heads, ends, meta_d


def worst(err: np.ndarray, names: list[str]) -> str:
    f, j = np.unravel_index(int(np.argmax(err)), err.shape)
    return f"{err.max() * 1000:.3f} mm at frame {f}, {names[j]}"


def assert_blender_matches(path: Path, rotations: np.ndarray, root_position: np.ndarray) -> np.ndarray:
    """Import `path` in Blender; its joints and End Sites must sit where animgan's FK puts them.
    Returns Blender's joint heads (T, 21, 3)."""
    heads, ends, meta = blender_import(path)
    T = len(rotations)
    # file frame i is Blender frame 1 + i, and the first file frame is not dropped
    assert meta["file_frames"] == T
    assert heads.shape == (T, sk.N_JOINTS, 3)
    assert meta["action_frame_range"] == [1.0, float(T)] or T == 1
    assert meta["keyframes_per_fcurve"] == [T]
    assert meta["scene_fps"] == pytest.approx(5.0)
    assert meta["parents"] == {n: (sk.JOINTS[p] if p >= 0 else None) for n, p in zip(sk.JOINTS, sk.PARENTS)}
    fk = forward_kinematics(rotations, root_position, with_end_sites=True) @ TO_BLENDER.T
    joint_err = np.linalg.norm(heads - fk[:, : sk.N_JOINTS], axis=-1)
    end_err = np.linalg.norm(ends - fk[:, sk.N_JOINTS :], axis=-1)
    assert joint_err.max() < TOL_M, f"joints off by {worst(joint_err, list(sk.JOINTS))}"
    assert end_err.max() < TOL_M, f"End Sites off by {worst(end_err, END_SITE_BONES)}"
    return heads


def first_clip(path: Path) -> Clip:
    take = next(bvh.read_takes(path))
    return take_to_clips(take)[0]


def export(clip_rot: np.ndarray, clip_root: np.ndarray, path: Path) -> Path:
    bvh_format.write(path, canonical_bvh.clip_to_bvh(clip_rot, clip_root))
    return path


def sample_file(sample_corpus: Path, pattern: str) -> Path:
    files = sorted((sample_corpus / "bvh").glob(pattern))
    assert files, f"the sample corpus has no bvh/{pattern}"
    return files[0]


def test_sample_corpus_clip_imports_in_blender(sample_corpus, tmp_path):
    clip = first_clip(sample_file(sample_corpus, "walk_*.bvh"))
    path = export(clip.rotations, clip.root_position, tmp_path / "walk.bvh")
    assert_blender_matches(path, clip.rotations, clip.root_position)


def test_real_bandai_clip_imports_in_blender(shared_data, tmp_path):
    src = shared_data / "bvh" / "dataset-1_walk_normal_001.bvh"
    if not src.is_file():
        pytest.skip(f"{src} not present")
    clip = first_clip(src)
    path = export(clip.rotations, clip.root_position, tmp_path / "bandai_walk.bvh")
    assert_blender_matches(path, clip.rotations, clip.root_position)


def test_comparison_catches_a_wrong_channel_order(sample_corpus, tmp_path):
    """Control: the same numbers labelled in another Euler order must fail the comparison, so a
    channel-order bug in the writer cannot pass unnoticed."""
    clip = first_clip(sample_file(sample_corpus, "wave_*.bvh"))
    b = canonical_bvh.clip_to_bvh(clip.rotations, clip.root_position)
    b.channels = [ch if len(ch) != 3 else ["xrotation", "yrotation", "zrotation"] for ch in b.channels]
    path = tmp_path / "wrong_order.bvh"
    bvh_format.write(path, b)
    with pytest.raises(AssertionError, match="off by"):
        assert_blender_matches(path, clip.rotations, clip.root_position)


def test_cli_export_bvh_imports_in_blender(sample_corpus, tmp_path):
    from animgan.pipeline.build import build
    from animgan.schemas import manifest as mf
    from animgan.schemas.shards import frames_array

    inputs = [sample_file(sample_corpus, "run_*.bvh"), sample_file(sample_corpus, "turn_*.bvh")]
    out = tmp_path / "ds"
    build(inputs, out, progress=False, workers=1)
    table = mf.read_table(out, columns=["seq_id", "rotations", "root_position", "joint_positions"])
    assert table.num_rows >= 2
    row = table.num_rows - 1
    sid = table.column("seq_id")[row].as_py()
    path = tmp_path / "exported.bvh"
    assert cli.main(["export-bvh", str(out), "--id", sid, "-o", str(path)]) == 0
    rot = frames_array(table.column("rotations"), row, 84).reshape(-1, sk.N_JOINTS, 4)
    root = frames_array(table.column("root_position"), row, 3)
    heads = assert_blender_matches(path, rot, root)
    # and against the positions the data set itself stores for training
    stored = frames_array(table.column("joint_positions"), row, 63).reshape(-1, sk.N_JOINTS, 3)
    err = np.linalg.norm(heads - stored @ TO_BLENDER.T, axis=-1)
    assert err.max() < TOL_M, f"stored joint_positions off by {worst(err, list(sk.JOINTS))}"
