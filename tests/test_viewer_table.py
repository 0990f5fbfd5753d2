"""The viewer's pure parts: the DuckDB clip table on a synthetic shard set (benchmarks/bench_viewer's
writer: counts against pyarrow, captions, nulls, parameters never in the SQL text) and the
retargeting review's maths (the fitted turn, bone angles, interpolation, which bones count)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest

from animgan.core import skeleton as sk
from animgan.ops import kinematics
from animgan.schemas import manifest as mf
from animgan.web.viewer import review, sources
from animgan.web.viewer.dataset import open_build
from animgan.web.viewer.table import NONE, Catalogue, Query, where_clause

if importlib.util.find_spec("benchmarks") is None:  # a top-level folder, as tests/test_bench_smoke.py says
    sys.path.append(str(Path(__file__).resolve().parents[1]))
from benchmarks.bench_viewer import write_synthetic  # noqa: E402


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    out = write_synthetic(tmp_path_factory.mktemp("synthetic") / "out", 3000, shard_rows=256)
    return (
        out,
        Catalogue(open_build(out)),
        mf.read_table(out, columns=["seq_id", "label", "split", "kind", "text", "derived_from", "n_frames"]),
    )


def test_counts_match_pyarrow(synthetic):
    _, cat, t = synthetic
    assert cat.total == t.num_rows == 3000
    for label in ("action03", "action41"):
        want = pc.sum(pc.equal(t["label"], label)).as_py()
        assert cat.query(Query(filters={"label": (label,)})).total == want > 0
    nulls = t["label"].null_count
    assert cat.query(Query(filters={"label": (NONE,)})).total == nulls > 0
    assert (
        cat.query(Query(filters={"label": (NONE, "action03")})).total
        == nulls + pc.sum(pc.equal(t["label"], "action03")).as_py()
    )
    mask = pc.and_(pc.equal(t["split"], "val"), pc.equal(t["kind"], "real"))
    assert cat.query(Query(filters={"split": ("val",), "kind": ("real",)})).total == pc.sum(mask).as_py()
    two = Query(min_s=1.0, max_s=2.0)
    assert cat.query(two).total == sum(1 for n in t["n_frames"].to_pylist() if 1.0 <= n / 5.0 <= 2.0)


def test_caption_search_and_paging(synthetic):
    _, cat, t = synthetic
    texts = [" ".join(x).lower() for x in t["text"].to_pylist()]
    want = {s for s, x in zip(t["seq_id"].to_pylist(), texts) if "kicks" in x and "left" in x}
    page = cat.query(Query(search="Kicks LEFT", size=500))
    assert page.total == len(want) > 0 and {r["seq_id"] for r in page.rows} == want
    seen = []
    for k in range(4):
        seen += [r["seq_id"] for r in cat.query(Query(sort="seq_id", page=k, size=100)).rows]
    assert seen == sorted(t["seq_id"].to_pylist())[:400]
    with pytest.raises(ValueError, match="cannot sort"):
        cat.query(Query(sort="label; DROP TABLE clips"))


def test_children_and_rows_of_the_synthetic_build(synthetic):
    _, cat, t = synthetic
    derived = [(s, d) for s, d in zip(t["seq_id"].to_pylist(), t["derived_from"].to_pylist()) if d]
    child, parents = derived[0]
    assert child in [c["seq_id"] for c in cat.children(parents[0])]
    row = cat.get(child)
    assert row is not None and row["derived_from"] == parents and cat.location(child) is not None
    assert cat.get("no-such-clip") is None and cat.location("no-such-clip") is None


def test_facet_counts_are_those_of_the_other_filters(synthetic):
    """Each menu's count of a value is the rows that picking it would show with every other
    filter, the search and the duration bounds as they are; the menu's own filter is left out."""
    _, cat, _ = synthetic
    searched = Query(filters={"split": ("train",)}, search="walks")
    q = Query(filters={"label": ("action03", "action22"), "split": ("train", "val")}, min_s=0.5)
    for query in (searched, q):
        for col, values in cat.facets(query).items():
            assert values, col
            for value, n in values[:6]:
                picked = Query(**{**query.__dict__, "filters": {**query.filters, col: (value,)}})
                assert cat.query(picked).total == n, (col, value)
    facets = cat.facets(q)
    # the label menu keeps every label choosable: its counts ignore the label filter itself
    others = Query(**{**q.__dict__, "filters": {"split": ("train", "val")}})
    assert sum(n for _, n in facets["label"]) == cat.query(others).total > cat.query(q).total
    assert len(facets["label"]) > 1
    # without a query: the whole build's counts, as /api/info gives them
    assert sum(n for _, n in cat.facets()["kind"]) == cat.total


def test_matching_says_which_clips_the_filters_keep(synthetic):
    _, cat, t = synthetic
    q = Query(filters={"label": ("action03",)})
    kept = cat.query(Query(filters={"label": ("action03",)}, size=3)).rows
    other = cat.query(Query(filters={"label": ("action41",)}, size=1)).rows[0]
    ids = [r["seq_id"] for r in kept] + [other["seq_id"], "no-such-clip"]
    assert sorted(cat.matching(q, ids)) == sorted(r["seq_id"] for r in kept)
    assert cat.matching(Query(), [other["seq_id"]]) == [other["seq_id"]] and cat.matching(q, []) == []


def test_request_values_are_parameters_never_sql_text():
    evil = "x' OR '1'='1"
    sql, params = where_clause(Query(filters={"label": (evil, NONE)}, search=f"{evil} drop", min_s=1.0))
    assert evil not in sql and "drop" not in sql and "'" not in sql
    assert params == [evil, evil.lower().split()[0], evil.lower().split()[1], evil.lower().split()[2], "drop", 1.0]
    assert sql.count("?") == len(params) and "label IS NULL" in sql


# ------------------------------------------------------------------------------ review maths
def _walking_joints(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    rot = np.zeros((n, sk.N_JOINTS, 4))
    rot[..., 0] = 1.0
    rot[:, :, 1:] = rng.normal(scale=0.15, size=(n, sk.N_JOINTS, 3))
    rot /= np.linalg.norm(rot, axis=-1, keepdims=True)
    root = np.stack([np.linspace(0, 1, n), np.full(n, 0.93), np.linspace(0, 2, n)], axis=1)
    return kinematics.forward_kinematics(rot, root, with_end_sites=True), root


def test_the_turn_and_shift_are_found_and_identical_bones_have_no_error():
    joints, root = _walking_joints()
    points = review.canonical_points(joints)
    turn, scale, shift = np.radians(37.0), 0.8, np.array([3.0, 0.1, -2.0])
    # the "source": the clip turned back, shrunk and moved, as normalisation undid it
    inverse = review.Alignment(-turn, 1.0, np.zeros(3))
    source = {n: (inverse.apply(p) - shift) / scale for n, p in points.items()}
    errors, align = review.review(joints, root, source, scale)
    assert align.yaw == pytest.approx(turn, abs=1e-9)
    assert np.nanmax(errors.degrees) < 1e-6 and np.allclose(errors.mean, 0, atol=1e-6)
    assert np.allclose(align.apply(source["Hips"]), root, atol=1e-9)
    assert len(errors.bones) == len(review.BONES)


def test_a_bent_bone_shows_its_angle_in_its_frame():
    joints, root = _walking_joints()
    points = review.canonical_points(joints)
    source = {n: p.copy() for n, p in points.items()}
    # frame 5: the left forearm turned 30 degrees about the elbow's vertical axis
    elbow, wrist = source["LeftForeArm"][5], source["LeftHand"][5]
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    v = wrist - elbow
    v = np.array([c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]])
    source["LeftHand"] = source["LeftHand"].copy()
    source["LeftHand"][5] = elbow + v
    errors = review.bone_errors(points, source, 0.0)
    k = errors.bones.index("LeftForeArm->LeftHand")
    horizontal = np.degrees(np.arccos(np.clip(np.dot(review.unit(v), review.unit(wrist - elbow)), -1, 1)))
    assert errors.degrees[5, k] == pytest.approx(horizontal, abs=1e-6) and horizontal > 1.0
    assert errors.worst_bone[5] in (k, errors.bones.index("LeftHand->LeftHandEnd"))
    others = np.delete(np.arange(len(errors.bones)), [k, errors.bones.index("LeftHand->LeftHandEnd")])
    assert np.nanmax(errors.degrees[:, others]) < 1e-6 and errors.worst[4] < 1e-6
    assert errors.summary()["bones"][0]["bone"] in ("LeftForeArm->LeftHand", "LeftHand->LeftHandEnd")


def test_sampling_and_the_bones_a_source_can_be_compared_on():
    t = np.array([0.0, 0.1, 0.25, 0.4])
    values = np.stack([t, 2 * t, -t], axis=1)[:, None, :]  # linear in time
    at = np.array([0.0, 0.05, 0.3, 0.4, 0.9])
    got = review.sample(t, values, at)
    assert np.allclose(got[:4, 0], np.stack([at[:4], 2 * at[:4], -at[:4]], axis=1)) and np.allclose(got[4], values[-1])
    have = {"Hips", "Neck", "Head", "LeftArm", "LeftForeArm", "LeftHand"}
    assert review.compared_bones(have) == [("Neck", "Head"), ("LeftArm", "LeftForeArm"), ("LeftForeArm", "LeftHand")]
    names = ["Hips", "Neck", "Head", "LeftUpLeg", "LeftLeg", "LeftToeEnd"]
    # each point to its nearest ancestor the source has: Neck -> Hips (no Spine/Chest), a toe tip -> the knee
    assert sources.point_bones(names) == ((1, 0), (2, 1), (3, 0), (4, 3), (5, 4))


def test_a_root_the_body_walks_away_from_is_no_bone():
    joints, _ = _walking_joints(40)  # hips travel 2.2 m
    bones = [(j, p) for j, p in enumerate(sk.PARENTS) if p >= 0]
    # Bandai-Namco's rig: a root node at the origin above the hips (point 0 of the rest)
    origin = np.concatenate([np.zeros((len(joints), 1, 3)), joints], axis=1)
    under = [(j + 1, p + 1) for j, p in bones] + [(1, 0)]
    assert sources.placement_roots(origin, under) == [0]
    keep, renumbered = sources.leave_out(under, origin.shape[1], [0])
    assert keep == list(range(1, origin.shape[1])) and sorted(renumbered) == sorted(bones)
    # a root on the floor under the hips, moving with them (Mixamo-like): a short bone, kept
    floor = origin.copy()
    floor[:, 0] = joints[:, 0] * [1.0, 0.0, 1.0]
    assert sources.placement_roots(floor, under) == []
    # the usual rig, rooted at the hips
    assert sources.placement_roots(joints, bones) == []
