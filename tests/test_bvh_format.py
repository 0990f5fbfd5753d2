"""BVH reader/writer: the grammar, and the round trip over all Euler orders (property tests)."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from animgan.adapters import bvh, labels
from animgan.adapters.base import AdapterError
from animgan.formats import bvh as bvh_format
from animgan.ops import bvh_kinematics

ORDERS = ["".join(p) for p in itertools.permutations("XYZ")]


def _random_bvh(draw_orders, n_joints, rng, six_everywhere=False):
    names, parents, offsets, channels, is_end = [], [], [], [], []
    for j in range(n_joints):
        names.append(f"J{j}")
        parents.append(-1 if j == 0 else int(rng.integers(0, j)))
        offsets.append(rng.normal(0, 10, 3))
        order = draw_orders[j % len(draw_orders)]
        rot = [f"{a.lower()}rotation" for a in order]
        pos = ["xposition", "yposition", "zposition"]
        channels.append(pos + rot if (j == 0 or six_everywhere) else rot)
        is_end.append(False)
    for j in range(n_joints):  # an End Site under every leaf
        if j not in parents:
            names.append(f"J{j}_EndSite")
            parents.append(j)
            offsets.append(rng.normal(0, 5, 3))
            channels.append([])
            is_end.append(True)
    order = sorted(range(len(names)), key=lambda i: _depth_first_key(i, parents))
    remap = {old: new for new, old in enumerate(order)}
    b = bvh_format.Bvh(
        [names[i] for i in order],
        [remap[parents[i]] if parents[i] >= 0 else -1 for i in order],
        np.array([offsets[i] for i in order]),
        [channels[i] for i in order],
        [is_end[i] for i in order],
        1 / 30,
        np.zeros((0, 0)),
    )
    n_ch = sum(len(c) for c in b.channels)
    frames = 7
    b.motion = rng.uniform(-180, 180, (frames, n_ch))
    for i, (chs, sl) in enumerate(zip(b.channels, b.channel_slices())):
        for k, c in enumerate(chs):
            if c.endswith("position"):
                b.motion[:, sl.start + k] = (
                    b.offsets[i]["xyz".index(c[0])] if (six_everywhere and i) else rng.normal(0, 50, frames)
                )
    return b


def _depth_first_key(i, parents):
    path = [i]
    while parents[path[-1]] >= 0:
        path.append(parents[path[-1]])
    return tuple(reversed(path))


@settings(max_examples=40, deadline=None)
@given(
    orders=st.lists(st.sampled_from(ORDERS), min_size=1, max_size=6),
    n=st.integers(1, 12),
    seed=st.integers(0, 10_000),
    six=st.booleans(),
)
def test_round_trip_any_euler_orders(orders, n, seed, six):
    b = _random_bvh(orders, n, np.random.default_rng(seed), six_everywhere=six)
    back = bvh_format.parse(bvh_format.format_bvh(b, precision=8))
    assert back.names == b.names and back.parents == b.parents and back.channels == b.channels
    p0, r0 = bvh_kinematics.world(b)
    p1, r1 = bvh_kinematics.world(back)
    np.testing.assert_allclose(p1, p0, atol=1e-4)
    np.testing.assert_allclose(r1, r0, atol=1e-6)


def test_euler_composition_is_intrinsic_in_listed_order():
    text = """HIERARCHY
ROOT A
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT B
  {
    OFFSET 0 1 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    End Site
    {
      OFFSET 1 0 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.04
0 0 0 90 0 0 0 90 0
"""
    b = bvh_format.parse(text)
    pos, rot = bvh_kinematics.world(b)
    # root: Rz(90); B at root + Rz(90) @ (0,1,0) = (-1, 0, 0); B's X rotation 90 sends its end (1,0,0) -> (1,0,0)
    np.testing.assert_allclose(pos[0, 1], [-1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(pos[0, 2], [-1, 1, 0], atol=1e-9)


@pytest.mark.parametrize(
    "mangle",
    [
        lambda t: t.replace("\n", "\r\n"),
        lambda t: t.replace("  ", "\t"),
        lambda t: t.replace("Frames: 1", "Frames:\t1").replace("Frame Time: 0.04", "Frame Time:   .04"),
        lambda t: t.replace("{", "  {  ").replace(" 0 0 0\n", "   0    0\t0   \n", 1),
        lambda t: t.replace("ROOT A\n{", "ROOT A {"),
        lambda t: (
            t[: t.index("Frame Time")] + t[t.index("Frame Time") :].replace(" 0 0 0\n", " 0\n0 0\n")
        ),  # ragged wrap
    ],
)
def test_whitespace_variants(mangle):
    base = """HIERARCHY
ROOT A
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  End Site
  {
    OFFSET 0 1 0
  }
}
MOTION
Frames: 1
Frame Time: 0.04
1 2 3 0 0 0
"""
    b = bvh_format.parse(mangle(base))
    assert b.n_frames == 1 and b.frame_time == pytest.approx(0.04)
    np.testing.assert_allclose(b.motion[0], [1, 2, 3, 0, 0, 0])


TWO_ROOTS = """HIERARCHY
ROOT A
{
  OFFSET 0 0 0
  CHANNELS 3 Xposition Yposition Zposition
}
ROOT B
{
  OFFSET 1 0 0
  CHANNELS 3 Zrotation Xrotation Yrotation
}
MOTION
Frames: 2
Frame Time: 0.1
1 1 1 0 0 0
2 2 2 0 0 0
"""


def test_several_roots():
    b = bvh_format.parse(TWO_ROOTS)
    assert b.parents == [-1, -1] and b.motion.shape == (2, 6)


@pytest.mark.parametrize(
    "edit,reason",
    [
        (lambda t: t[: t.index("MOTION")], "no MOTION"),
        (lambda t: t.replace("Frames: 2", "Frames: 3"), "truncated"),
        (lambda t: t.rstrip()[:-2], "mid-frame"),
        (lambda t: t.replace("2 2 2 0 0 0", "2 2 x 0 0 0"), "non-numeric"),
        (lambda t: t.replace("2 2 2 0 0 0", "2 2 nan 0 0 0"), "non-finite"),
        (lambda t: t.replace("2 2 2 0 0 0", "2 2 2 0 0 0 # last frame"), "non-numeric"),  # no comments
        (lambda t: t.replace("Frame Time: 0.1", "Frame Time: 0"), "Frame Time"),
        (lambda t: t.replace("Frame Time: 0.1", "Frame Time: -1"), "Frame Time"),
        (lambda t: t.replace("Frames: 2", "Frames: 0"), "Frames"),
        (lambda t: t.replace("ROOT B", "ROOT A"), "duplicate"),
        (lambda t: t.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation"), "channel"),
        (lambda t: t.replace("CHANNELS 3 Zrotation", "CHANNELS 9 Zrotation"), "CHANNELS 9"),
        (lambda t: t.replace("}\nMOTION", "MOTION"), "unclosed"),
        (lambda t: "NONSENSE\n" + t, "HIERARCHY"),
        (lambda t: t.replace("Frames: 2", "Frames: 999999999999"), "limit"),
    ],
)
def test_errors_are_precise(edit, reason, tmp_path):
    good = TWO_ROOTS
    f = tmp_path / "bad.bvh"
    f.write_text(edit(good))
    with pytest.raises(AdapterError) as e:
        bvh.read(f)
    assert str(f) in str(e.value) and reason.lower() in str(e.value).lower()


def _numpy_values(chunk: str) -> np.ndarray:
    """The reference reading: numpy's loadtxt, or fromstring for ragged lines (the old path)."""
    try:
        return np.loadtxt(chunk.splitlines(), dtype=np.float64, comments=None, ndmin=2).ravel()
    except ValueError:
        return np.fromstring(chunk, sep=" ")


def test_motion_numbers_read_by_arrow_are_numpys_to_the_bit():
    """The motion block goes through Arrow's split and cast; every double must be the one numpy
    reads, in every way BVH writers print numbers (bits compared: -0.0 and subnormals too)."""
    rng = np.random.default_rng(7)
    v = np.concatenate(
        [rng.normal(0, 90, 3000), rng.normal(0, 1e-6, 500), 10.0 ** rng.uniform(-320, 300, 500), [0.0, -0.0, 5e-324]]
    )
    v *= np.where(rng.random(len(v)) < 0.5, -1, 1)
    formats = [repr, "{:.6f}".format, "{:.9g}".format, "{:e}".format, "{:.17g}".format, "{:+.3E}".format]
    tokens = [formats[i % len(formats)](x) for i, x in enumerate(v.tolist())]
    tokens[:6] = ["1.", ".5", "+7", "-0", "00012", "1E5"]
    width = 8
    lines = [" ".join(tokens[i : i + width]) for i in range(0, len(tokens) - len(tokens) % width, width)]
    for sep in (" ", "\t", "  "):
        chunk = "\r\n".join(ln.replace(" ", sep) for ln in lines) + " \n"
        got, want = bvh_format._chunk_values(chunk), _numpy_values(chunk)
        assert bvh_format._arrow_values(chunk.strip()) is not None  # the fast path read it
        assert got.shape == want.shape and np.array_equal(got.view(np.int64), want.view(np.int64))


@pytest.mark.parametrize("text", ["1 2 x 4", "1 2 3,5", "1 2\u00a03 4", "1 0x10 2", "1 2 \udc80 3"])
def test_what_arrow_refuses_numpy_decides(text):
    """A token Arrow cannot read sends the chunk to numpy, whose error (or reading) stands."""
    assert bvh_format._arrow_values(text) is None
    try:
        want = _numpy_values(text)
    except ValueError:
        with pytest.raises(bvh_format.BvhFormatError, match="non-numeric"):
            bvh_format._chunk_values(text)
    else:
        assert np.array_equal(bvh_format._chunk_values(text), want)


def test_shared_bvh_motion_is_the_same_on_both_paths(shared_data):
    """Real files (Bandai-Namco, Xia, CMU-style exports): the Arrow reading equals numpy's."""
    files = sorted((shared_data / "bvh").glob("*.bvh"))
    assert files
    for f in files:
        text = f.read_text(encoding="utf-8", errors="replace")
        start = bvh_format._parse_motion_header(text, text.upper().index("MOTION") + 6)[2]
        block = text[start:]
        want = _numpy_values(block)
        got = bvh_format._chunk_values(block)
        assert np.array_equal(got.view(np.int64), want.view(np.int64)), f.name


def test_empty_and_binary_files(tmp_path):
    for name, data in (("empty.bvh", b""), ("bin.bvh", bytes(range(256)) * 10)):
        f = tmp_path / name
        f.write_bytes(data)
        with pytest.raises(AdapterError, match=name):
            bvh.read(f)


def test_every_shared_bvh_parses(shared_data):
    for f in sorted((shared_data / "bvh").glob("*.bvh")):
        b = bvh.read(f)
        assert b.n_frames > 0 and np.isfinite(b.motion).all(), f


def test_translation_channels_replace_the_offset_as_blender_reads_them(shared_data):
    """Bandai-Namco files carry 6 channels on every joint; the Hips OFFSET is a rest value that
    the channels replace (Blender and bvhio agree), so the hips stand ~0.93 m high, not 1.87."""
    b = bvh.read(shared_data / "bvh" / "dataset-1_walk_normal_001.bvh")
    pos, _ = bvh_kinematics.world(b)
    hips = b.names.index("Hips")
    assert 80 < np.median(pos[:, hips, 1]) < 110


def test_euler_matrices_match_scipy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    ang = rng.uniform(-180, 180, (50, 3))
    for order in ORDERS:
        np.testing.assert_allclose(
            bvh_kinematics.euler_matrices(order, ang),
            Rotation.from_euler(order, ang, degrees=True).as_matrix(),
            atol=1e-12,
        )


def test_euler_matrices_two_axes_and_stacked_shapes():
    from scipy.spatial.transform import Rotation

    ang = np.random.default_rng(1).uniform(-180, 180, (7, 5, 2))
    got = bvh_kinematics.euler_matrices("ZX", ang)
    want = Rotation.from_euler("ZX", ang.reshape(-1, 2), degrees=True).as_matrix().reshape(7, 5, 3, 3)
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_cmu_descriptions_follow_an_edited_table(tmp_path):
    table = tmp_path / "cmu-mocap-index-CMU_data.csv"
    table.write_text("Subject,Trial #,Motion Description\n2,3,walk forward\n")
    assert labels.labels_for(tmp_path / "02_03.bvh")["label"] == "walk forward"
    table.write_text('Subject,Trial #,Motion Description\n2,3,"run in a circle, then stop"\n')
    assert labels.labels_for(tmp_path / "02_03.bvh")["label"] == "run in a circle, then stop"
