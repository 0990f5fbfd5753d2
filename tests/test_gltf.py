"""`animgan export-gltf` and the glTF writer: the file reads back with pygltflib, holds the canonical
skeleton, and its own TRS data (forward kinematics here, in numpy) put every joint where animgan's
FK does; Blender's glTF importer poses the armature where its BVH importer poses the BVH export.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pygltflib
import pytest
from test_blender import END_SITE_BONES, TO_BLENDER, blender_import, export, first_clip, sample_file, worst

from animgan import cli
from animgan.core import skeleton as sk
from animgan.formats import gltf
from animgan.ops import canonical_bvh
from animgan.ops.canonical_gltf import clip_to_gltf
from animgan.ops.kinematics import forward_kinematics

FK_TOL_M = 1e-5
BLENDER_TOL_M = 1e-3
BLENDER_SCRIPT = Path(__file__).with_name("blender_gltf_import.py")
END_NAMES = [n + "_EndSite" for n in END_SITE_BONES]  # the glTF leaf nodes, in sk.END_SITES order

# ------------------------------------------------------------------------- reading the file back


def _accessor(g: pygltflib.GLTF2, index: int) -> np.ndarray:
    """An accessor's float32 data as (count, components)."""
    acc = g.accessors[index]
    view = g.bufferViews[acc.bufferView]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc.type]
    assert acc.componentType == pygltflib.FLOAT and not view.byteStride
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    blob = g.binary_blob()
    return np.frombuffer(blob, dtype="<f4", count=acc.count * width, offset=start).reshape(acc.count, width)


def _quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def read_glb(path: Path) -> dict:
    """What a glTF viewer sees: node names and parents, rest TRS, the animation's keyed TRS per
    node, and world positions per frame by FK over the file's own TRS (T, nodes, 3)."""
    g = pygltflib.GLTF2().load(str(path))
    n = len(g.nodes)
    parent = [-1] * n
    for i, node in enumerate(g.nodes):
        for c in node.children or []:
            parent[c] = i
    (anim,) = g.animations
    times = None
    trans = {
        i: np.asarray(node.translation or [0.0, 0.0, 0.0], dtype=np.float64)[None] for i, node in enumerate(g.nodes)
    }
    rot = {
        i: np.asarray(node.rotation or [0.0, 0.0, 0.0, 1.0], dtype=np.float64)[None] for i, node in enumerate(g.nodes)
    }
    for ch in anim.channels:
        s = anim.samplers[ch.sampler]
        assert s.interpolation == "LINEAR"
        t = _accessor(g, s.input)[:, 0]
        times = t if times is None else times
        assert np.array_equal(t, times)
        values = _accessor(g, s.output).astype(np.float64)
        {"translation": trans, "rotation": rot}[ch.target.path][ch.target.node] = values
    assert times is not None
    T = len(times)
    world_r = [np.eye(3)] * n
    world_p = np.zeros((T, n, 3))
    for i in range(n):  # glTF lists no order; this file's parents come first (checked below)
        p = parent[i]
        assert p < i
        r_local = np.broadcast_to(_quat_xyzw_to_matrix(rot[i]), (T, 3, 3))
        t_local = np.broadcast_to(trans[i], (T, 3))
        if p < 0:
            world_r[i], world_p[:, i] = r_local, t_local
        else:
            world_r[i] = world_r[p] @ r_local
            world_p[:, i] = world_p[:, p] + (world_r[p] @ t_local[..., None])[..., 0]
    return {
        "gltf": g,
        "names": [node.name for node in g.nodes],
        "parents": parent,
        "times": times,
        "channels": sorted((g.nodes[c.target.node].name, c.target.path) for c in anim.channels),
        "world": world_p,
    }


def joint_world(r: dict) -> np.ndarray:
    """World positions (T, 26, 3) of the 21 joints then the 5 End Sites, by node name."""
    idx = {n: i for i, n in enumerate(r["names"])}
    return r["world"][:, [idx[n] for n in list(sk.JOINTS) + END_NAMES]]


def _write(tmp_path: Path, rot: np.ndarray, root: np.ndarray, name: str = "clip.glb", fps: float = 5.0) -> Path:
    path = tmp_path / name
    gltf.write(path, clip_to_gltf(rot, root, fps=fps))
    return path


@pytest.fixture(scope="module")
def walk(sample_corpus):
    return first_clip(sample_file(sample_corpus, "walk_*.bvh"))


@pytest.fixture(scope="module")
def built(sample_corpus, tmp_path_factory):
    """A build of two sample BVH files, and its table."""
    from animgan.pipeline.build import build
    from animgan.schemas import manifest as mf

    out = tmp_path_factory.mktemp("gltf_build") / "ds"
    build(
        [sample_file(sample_corpus, "run_*.bvh"), sample_file(sample_corpus, "wave_*.bvh")],
        out,
        progress=False,
        workers=1,
    )
    return out, mf.read_table(out, columns=["seq_id", "rotations", "root_position", "joint_positions", "fps"])


# ------------------------------------------------------------------------------------ the file


def test_file_holds_the_canonical_skeleton_and_one_channel_per_joint(walk, tmp_path):
    path = _write(tmp_path, walk.rotations, walk.root_position)
    r = read_glb(path)
    g = r["gltf"]
    names, parents, offsets, is_end = canonical_bvh.canonical_hierarchy()
    assert r["names"] == ["Armature", *names]  # one top node: the armature
    assert r["parents"] == [-1] + [p + 1 for p in parents]
    for i, name in enumerate(names):
        node = g.nodes[i + 1]
        assert node.rotation is None and node.scale is None and node.matrix is None
        np.testing.assert_allclose(node.translation, offsets[i], atol=1e-12)
        if not is_end[i]:
            np.testing.assert_allclose(node.translation, sk.OFFSETS[sk.INDEX[name]], atol=1e-12)
    ends = {n: g.nodes[r["names"].index(n + "_EndSite")].translation for n in END_SITE_BONES}
    for j, off in sk.END_SITES.items():
        np.testing.assert_allclose(ends[sk.JOINTS[j]], off, atol=1e-12)
    # a skin over every node, its inverse bind matrices those of the rest pose
    (skin,) = g.skins
    assert skin.joints == list(range(1, len(names) + 1)) and skin.skeleton == 0
    ibm = _accessor(g, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
    rest = read_glb(_write(tmp_path, np.tile([1.0, 0, 0, 0], (1, sk.N_JOINTS, 1)), sk.OFFSETS[:1], "rest.glb"))
    np.testing.assert_allclose(ibm[:, :3, 3], -rest["world"][0, 1:], atol=1e-6)
    np.testing.assert_allclose(ibm[:, :3, :3], np.tile(np.eye(3), (len(names), 1, 1)), atol=0)
    # LINEAR keys at the clip's rate: a rotation channel per joint, a translation for the root
    assert r["channels"] == sorted([(n, "rotation") for n in sk.JOINTS] + [("Hips", "translation")])
    np.testing.assert_allclose(r["times"], np.arange(walk.n_frames) / 5.0, atol=1e-6)
    assert g.scenes[g.scene].nodes == [0] and not g.meshes
    assert path.read_bytes()[:4] == b"glTF"


def assert_fk_matches(path: Path, rot: np.ndarray, root: np.ndarray, tol: float = FK_TOL_M) -> float:
    want = forward_kinematics(rot, root, with_end_sites=True)
    err = np.linalg.norm(joint_world(read_glb(path)) - want, axis=-1)
    assert err.shape == want.shape[:2]
    assert err.max() < tol, f"glTF FK off by {worst(err, list(sk.JOINTS) + END_NAMES)}"
    return float(err.max())


def test_fk_over_the_files_trs_is_animgans_fk(walk, tmp_path):
    assert np.ptp(walk.root_position[:, [0, 2]], axis=0).max() > 1.0  # a clip that goes somewhere
    assert_fk_matches(_write(tmp_path, walk.rotations, walk.root_position), walk.rotations, walk.root_position)


def test_fk_of_a_real_clip(shared_data, tmp_path):
    src = shared_data / "bvh" / "dataset-1_walk_normal_001.bvh"
    if not src.is_file():
        pytest.skip(f"{src} not present")
    clip = first_clip(src)
    path = _write(tmp_path, clip.rotations, clip.root_position)
    assert_fk_matches(path, clip.rotations, clip.root_position)


def test_fk_comparison_catches_a_swapped_quaternion_order(walk, tmp_path):
    """Control: w, x, y, z written where glTF wants x, y, z, w must fail the comparison."""
    good = clip_to_gltf(walk.rotations, walk.root_position)
    from dataclasses import replace

    wrong = replace(good, rotations=good.rotations[..., [3, 0, 1, 2]])
    path = tmp_path / "wrong.glb"
    gltf.write(path, wrong)
    with pytest.raises(AssertionError, match="off by"):
        assert_fk_matches(path, walk.rotations, walk.root_position)


def test_writer_refuses_what_it_cannot_write(walk, tmp_path):
    from dataclasses import replace

    good = clip_to_gltf(walk.rotations, walk.root_position)
    bad = {
        "not unit": replace(good, rotations=good.rotations * 2),
        "fps": replace(good, fps=0.0),
        "root frames": replace(good, root_translation=good.root_translation[:-1]),
        "parents": replace(good, parents=[-1] + good.parents[2:] + [0]),
        "nan": replace(good, offsets=np.full_like(good.offsets, np.nan)),
    }
    for case, anim in bad.items():
        with pytest.raises(gltf.GltfFormatError):
            gltf.write(tmp_path / f"{case}.glb", anim)
        assert not (tmp_path / f"{case}.glb").exists(), case
    assert not list(tmp_path.iterdir())  # no temporaries left behind


# ------------------------------------------------------------------------------------- the CLI


def test_cli_exports_a_built_clip_and_a_generated_bvh(built, tmp_path):
    from animgan.schemas.shards import frames_array

    out, table = built
    row = table.num_rows - 1
    sid = table.column("seq_id")[row].as_py()
    rot = frames_array(table.column("rotations"), row, 84).reshape(-1, sk.N_JOINTS, 4)
    root = frames_array(table.column("root_position"), row, 3)
    by_id = tmp_path / "by_id.glb"
    assert cli.main(["export-gltf", str(out), "--id", sid, "-o", str(by_id)]) == 0
    assert_fk_matches(by_id, rot, root)
    stored = frames_array(table.column("joint_positions"), row, 63).reshape(-1, sk.N_JOINTS, 3)
    err = np.linalg.norm(joint_world(read_glb(by_id))[:, : sk.N_JOINTS] - stored, axis=-1)
    assert err.max() < 1e-4  # the data set's own float32 positions
    assert read_glb(by_id)["gltf"].animations[0].name == sid
    # a BVH as `animgan generate` writes it (the canonical export) converts to the same motion
    bvh_path = tmp_path / "generated.bvh"
    assert cli.main(["export-bvh", str(out), "--id", sid, "-o", str(bvh_path)]) == 0
    by_bvh = tmp_path / "by_bvh.glb"
    assert cli.main(["export-gltf", "--bvh", str(bvh_path), "-o", str(by_bvh)]) == 0
    assert_fk_matches(by_bvh, rot, root, tol=1e-4)  # BVH text keeps 6 decimals of degrees
    np.testing.assert_allclose(read_glb(by_bvh)["times"], np.arange(len(rot)) / 5.0, atol=1e-6)


def test_cli_usage_and_missing_clips(built, tmp_path, capsys):
    out, _ = built
    glb = tmp_path / "x.glb"
    bvh_path = tmp_path / "x.bvh"
    bvh_path.write_text("not a bvh")
    usage = [
        ["export-gltf", "-o", str(glb)],  # neither
        ["export-gltf", str(out), "--id", "a", "--bvh", str(bvh_path), "-o", str(glb)],  # both
        ["export-gltf", "--id", "a", "-o", str(glb)],  # --id without OUT
        ["export-gltf", str(out), "--bvh", str(bvh_path), "-o", str(glb)],  # OUT with --bvh
    ]
    for argv in usage:
        assert cli.main(argv) == 2, argv
        assert "export-gltf" in capsys.readouterr().err
    for argv, says in (
        (["export-gltf", str(out), "--id", "nope", "-o", str(glb)], "no clip with seq_id 'nope'"),
        (["export-gltf", "--bvh", str(tmp_path / "missing.bvh"), "-o", str(glb)], "missing.bvh"),
        (["export-gltf", "--bvh", str(bvh_path), "-o", str(glb)], "x.bvh"),
        (["export-gltf", str(tmp_path / "not_built"), "--id", "a", "-o", str(glb)], "not_built"),
    ):
        assert cli.main(argv) == 1, argv
        err = capsys.readouterr().err.strip()
        assert says in err and len(err.splitlines()) == 1, (argv, err)
    assert not glb.exists()


# ---------------------------------------------------------------------------------- in Blender


def blender_import_gltf(path: Path, fps: int = 5) -> tuple[dict[str, np.ndarray], dict]:
    """Blender's glTF import of `path`: pose-bone heads (T, 3) by bone name, and the meta."""
    blender = shutil.which("blender")
    assert blender, "blender is not installed"
    out, meta = path.with_suffix(".heads.json"), path.with_suffix(".meta.json")
    cmd = [blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(BLENDER_SCRIPT), "--"]
    cmd += [str(path), str(out), "--fps", str(fps), "--meta", str(meta)]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=120)
    if r.returncode == 3:  # blender_gltf_import.NO_NUMPY
        pytest.skip("Blender's Python has no numpy, which its glTF importer needs (apt-get install python3-numpy)")
    assert r.returncode == 0 and out.is_file(), (
        f"blender failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    )
    heads = {k: np.asarray(v, dtype=np.float64) for k, v in json.loads(out.read_text()).items()}
    return heads, json.loads(meta.read_text())


def assert_blender_gltf_matches_bvh(glb: Path, bvh_file: Path, rot: np.ndarray, root: np.ndarray) -> float:
    """Blender's armature from the .glb has every joint head (and End Site) where Blender's BVH
    import of the same clip has it, in every frame.  Returns the largest difference (m)."""
    heads, meta = blender_import_gltf(glb)
    T = len(rot)
    assert meta["objects"] == [["Armature", "ARMATURE"]]  # no mesh, no empties: one armature
    assert meta["frames"] == [0, T - 1] and meta["keyed_frames"] == [float(i) for i in range(T)]
    names, parents, _, _ = canonical_bvh.canonical_hierarchy()
    assert meta["parents"] == {n: (names[p] if p >= 0 else None) for n, p in zip(names, parents)}
    got = np.stack([heads[n] for n in list(sk.JOINTS) + END_NAMES], axis=1)
    assert got.shape == (T, sk.N_JOINTS + len(END_NAMES), 3)
    bvh_heads, bvh_ends, _ = blender_import(bvh_file)
    want = np.concatenate([bvh_heads, bvh_ends], axis=1)
    err = np.linalg.norm(got - want, axis=-1)
    assert err.max() < BLENDER_TOL_M, (
        f"glTF in Blender off the BVH in Blender by {worst(err, list(sk.JOINTS) + END_NAMES)}"
    )
    fk = forward_kinematics(rot, root, with_end_sites=True) @ TO_BLENDER.T
    assert np.linalg.norm(got - fk, axis=-1).max() < BLENDER_TOL_M
    return float(err.max())


@pytest.mark.blender
def test_blender_imports_the_gltf_where_it_imports_the_bvh(built, tmp_path):
    if shutil.which("blender") is None:
        pytest.skip("blender is not installed (apt-get install -y blender)")
    from animgan.schemas.shards import frames_array

    out, table = built
    sid = table.column("seq_id")[0].as_py()
    rot = frames_array(table.column("rotations"), 0, 84).reshape(-1, sk.N_JOINTS, 4)
    root = frames_array(table.column("root_position"), 0, 3)
    glb, bvh_file = tmp_path / "clip.glb", tmp_path / "clip.bvh"
    assert cli.main(["export-gltf", str(out), "--id", sid, "-o", str(glb)]) == 0
    assert cli.main(["export-bvh", str(out), "--id", sid, "-o", str(bvh_file)]) == 0
    err = assert_blender_gltf_matches_bvh(glb, bvh_file, rot, root)
    print(f"glTF vs BVH in Blender: {err * 1000:.4f} mm over {len(rot)} frames")


@pytest.mark.blender
def test_blender_comparison_catches_a_swapped_quaternion_order(walk, tmp_path):
    if shutil.which("blender") is None:
        pytest.skip("blender is not installed (apt-get install -y blender)")
    from dataclasses import replace

    good = clip_to_gltf(walk.rotations, walk.root_position)
    glb = tmp_path / "wrong.glb"
    gltf.write(glb, replace(good, rotations=good.rotations[..., [3, 0, 1, 2]]))
    bvh_file = export(walk.rotations, walk.root_position, tmp_path / "walk.bvh")
    with pytest.raises(AssertionError, match="off the BVH in Blender"):
        assert_blender_gltf_matches_bvh(glb, bvh_file, walk.rotations, walk.root_position)
    # and the right file of the same clip passes
    ok = _write(tmp_path, walk.rotations, walk.root_position, "right.glb")
    assert assert_blender_gltf_matches_bvh(ok, bvh_file, walk.rotations, walk.root_position) < BLENDER_TOL_M
