"""The viewer's JSON API through Flask's test client on the sample build: filters, sort, paging and
search against an independent reading of the shards, lineage both ways, clip frames, the
retargeting review of a BVH clip (and a source that is gone or changed), and hostile requests,
each answered 4xx without touching anything."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from animgan.schemas import manifest as mf
from animgan.web.viewer.app import create_app
from tests.test_viewer_builds import one_file_build, sample_build


def bandai_walk(seconds: float = 37.0, fps: float = 30.0, start_z: float = -4.0):
    """A walk on the sample corpus's Bandai-Namco-style rig (cm, Z up, translations on every joint)
    under a `joint_Root` that stays at the origin while the hips walk away from it, as that data
    set's takes do: (the BVH record, the motion it was made from)."""
    from animgan.formats.bvh import Bvh
    from animgan.pipeline.sample_corpus import SampleMotion, make_motion
    from animgan.pipeline.samples.bvh import rig_bvh

    rot, root = make_motion("walk", "neutral", fps, seconds, np.random.default_rng(3))
    root[:, 2] += start_z  # the performer starts metres from the scene's origin
    motion = SampleMotion("long_walk_00", "walk", "neutral", "synthetic99", fps, rot, root)
    b = rig_bvh(rot, root, fps, "bandai")
    still = ["xposition", "yposition", "zposition", "zrotation", "xrotation", "yrotation"]
    return (
        Bvh(
            ["joint_Root", *b.names],
            [-1, *[p + 1 for p in b.parents]],  # the hips (-1) under the new root (0)
            np.concatenate([np.zeros((1, 3)), b.offsets]),
            [still, *b.channels],
            [False, *b.is_end],
            b.frame_time,
            np.concatenate([np.zeros((b.n_frames, len(still))), b.motion], axis=1),
        ),
        motion,
    )


def long_walk_build(tmp_path_factory) -> Path:
    """A build of one 37 s Bandai-style walk (one clip of 185 frames at 5 fps), once per session."""
    from animgan.formats.bvh import write
    from animgan.pipeline.build import build
    from animgan.pipeline.samples.labels import write_labels

    folder = tmp_path_factory.getbasetemp() / "viewer-long-walk"
    if not (mf.snapshot(folder / "out") / mf.MANIFEST).is_file():
        (folder / "in").mkdir(parents=True, exist_ok=True)
        bvh, motion = bandai_walk()
        path = folder / "in" / "bandai_dataset-1" / "dataset-1_walk_long_001.bvh"
        path.parent.mkdir(exist_ok=True)
        write(path, bvh)
        write_labels(path, motion, "bandai")
        build([folder / "in"], folder / "out", progress=False, workers=1)
    return folder / "out"


@pytest.fixture(scope="module")
def viewer_build(tmp_path_factory, sample_corpus) -> Path:
    return sample_build(tmp_path_factory, sample_corpus)


@pytest.fixture(scope="module")
def client(viewer_build):
    return create_app(viewer_build).test_client()


@pytest.fixture(scope="module")
def rows(viewer_build) -> list[dict]:
    """Every clip of the build, read with pyarrow through the manifests (the oracle)."""
    cols = ["seq_id", "label", "style", "split", "kind", "n_frames", "fps", "derived_from", "operator", "source_path"]
    out = mf.read_table(viewer_build, columns=cols).to_pylist()
    for sub in ("augmented", "negatives"):
        out += mf.read_stage_table(viewer_build, viewer_build / sub, columns=cols).to_pylist()
    return out


def every_page(client, query: str, size: int) -> tuple[int, list[dict]]:
    got, page, total = [], 0, None
    while True:
        r = client.get(f"/api/clips?{query}&size={size}&page={page}").json
        total = r["total"]
        got += r["rows"]
        if not r["rows"]:
            return total, got
        page += 1


def test_the_table_lists_every_clip_and_filters_narrow_it(client, rows):
    assert client.get("/api/clips").json["total"] == len(rows)
    walk = [r for r in rows if r["label"] == "walk"]
    r = client.get("/api/clips?label=walk&size=500").json
    assert 0 < r["total"] == len(walk) < len(rows)
    assert {x["seq_id"] for x in r["rows"]} == {x["seq_id"] for x in walk}
    # two values of one filter are either; two filters are both
    both = client.get("/api/clips?label=walk&label=run&split=train&size=500").json
    want = [x for x in rows if x["label"] in ("walk", "run") and x["split"] == "train"]
    assert {x["seq_id"] for x in both["rows"]} == {x["seq_id"] for x in want}
    kinds = Counter(x["kind"] for x in rows)
    for kind, n in kinds.items():
        assert client.get(f"/api/clips?kind={kind}").json["total"] == n
    long = [x for x in rows if x["n_frames"] / x["fps"] >= 10]
    assert client.get("/api/clips?min_s=10").json["total"] == len(long)
    facets = client.get("/api/info").json["facets"]
    assert dict(map(tuple, facets["kind"])) == dict(kinds)


def test_facet_counts_follow_the_other_filters(client, rows):
    facets = client.get("/api/facets?label=walk&split=train").json
    shown = client.get("/api/clips?label=walk&split=train&size=500").json
    # a menu's counts are what picking each value would show with the other filters as they are
    assert dict(map(tuple, facets["label"]))["walk"] == shown["total"] > 0
    assert sum(n for _, n in facets["kind"]) == shown["total"]
    assert dict(map(tuple, facets["kind"])) == dict(Counter(x["kind"] for x in shown["rows"]))
    runs = client.get("/api/clips?label=run&split=train").json["total"]
    assert dict(map(tuple, facets["label"]))["run"] == runs > 0  # the label menu's own filter is left out
    splits = dict(map(tuple, facets["split"]))
    assert splits == dict(Counter(x["split"] for x in rows if x["label"] == "walk"))
    assert client.get("/api/facets?sort=label;DROP").status_code == 400


def test_the_page_learns_whether_its_stage_clips_are_still_in_the_rows(client, rows):
    walk = next(x for x in rows if x["label"] == "walk")
    run = next(x for x in rows if x["label"] == "run")
    r = client.get(f"/api/clips?label=walk&size=1&has={walk['seq_id']}&has={run['seq_id']}").json
    assert r["has"] == [walk["seq_id"]]  # kept though not on this one-row page, unless it is first
    assert client.get("/api/clips?label=walk").json["has"] == []
    assert client.get("/api/clips?has=..%2Fmanifest.json").status_code == 400
    assert client.get("/api/clips?" + "&".join(f"has={i:020x}" for i in range(9))).status_code == 400


def test_sorting_and_paging_cover_every_clip_once(client, rows):
    total, got = every_page(client, "sort=duration&order=desc", 7)
    assert total == len(rows) == len(got) == len({x["seq_id"] for x in got})
    d = [x["duration"] for x in got]
    assert d == sorted(d, reverse=True) and d[0] > d[-1]
    _, by_label = every_page(client, "sort=label", 10)
    labels = [x["label"] for x in by_label if x["label"] is not None]
    assert labels == sorted(labels)
    assert [x["label"] for x in by_label[len(labels) :]] == [None] * (len(by_label) - len(labels))  # nulls last


def test_search_finds_words_anywhere_in_a_clip_s_text(client, rows):
    tired = {x["seq_id"] for x in rows if x["style"] == "tired" or "tired" in x["source_path"]}
    got = client.get("/api/clips?q=TIRED&size=500").json
    assert got["total"] == len(tired) > 0 and {x["seq_id"] for x in got["rows"]} == tired
    narrower = client.get("/api/clips?q=tired+squat&size=500").json["rows"]
    assert 0 < len(narrower) < len(tired) and all(x["label"] == "squat" for x in narrower)
    assert client.get("/api/clips?q=no-such-word").json["total"] == 0


def test_lineage_leads_from_a_derived_clip_to_its_parents_and_back(client, rows):
    for kind in ("augmented", "negative"):
        clip = next(x for x in rows if x["kind"] == kind)
        d = client.get(f"/api/clip/{clip['seq_id']}").json
        assert d["operator"] == clip["operator"] and d["operator"]
        assert [p["seq_id"] for p in d["parents"]] == clip["derived_from"]
        assert not d["reviewable"] and "derived clip" in d["review_note"]
        parent = client.get(f"/api/clip/{clip['derived_from'][0]}").json
        assert parent["kind"] == "real" and clip["seq_id"] in [c["seq_id"] for c in parent["children"]]
        assert parent["parents"] == []


def test_motion_of_one_clip_and_of_several_together(client, rows):
    clip = rows[0]
    p = client.get(f"/api/clip/{clip['seq_id']}/motion").json
    assert p["n_frames"] == clip["n_frames"] and len(p["positions"]) == p["n_frames"] * p["n_points"] * 3
    two = client.get(f"/api/motion?id={rows[0]['seq_id']}&id={rows[1]['seq_id']}").json
    assert [c["seq_id"] for c in two] == [rows[0]["seq_id"], rows[1]["seq_id"]]


def test_the_review_of_a_bvh_clip(client, rows):
    clip = next(x for x in rows if x["kind"] == "real" and "walk" in x["source_path"])
    r = client.get(f"/api/clip/{clip['seq_id']}/review")
    assert r.status_code == 200, r.json
    r = r.json
    can, src, err = r["canonical"], r["source"], r["errors"]
    assert can["n_frames"] == clip["n_frames"] == len(err["mean"]) == len(err["worst"])
    assert src["fps"] > can["fps"] and src["n_frames"] > can["n_frames"]  # the source at its own rate
    assert r["source_info"]["adapter"] == "bvh" and r["source_info"]["mapping"]["Hips"]
    mean, worst = np.array(err["mean"], float), np.array(err["worst"], float)
    assert (worst >= mean - 1e-9).all() and 0 <= err["all"]["median"] < 5 and err["all"]["max"] < 60
    assert {b["bone"] for b in err["bones"]} >= {"LeftArm->LeftForeArm", "RightLeg->RightFoot", "Hips->Spine"}
    # the source skeleton is put in the clip's frame: its hips follow the clip's root
    cp = np.array(can["positions"]).reshape(can["n_frames"], -1, 3)
    sp = np.array(src["positions"]).reshape(src["n_frames"], -1, 3)
    k = np.clip(np.round((np.arange(len(cp)) / can["fps"] - src["start"]) * src["fps"]).astype(int), 0, len(sp) - 1)
    assert np.median(np.linalg.norm(cp[:, 0] - sp[k, 0], axis=1)) < 0.05


def test_the_review_leaves_out_a_root_that_is_no_bone(tmp_path_factory):
    """A Bandai-style take: its `joint_Root` stays at the origin while the hips walk 40 m away. The
    source skeleton is drawn without it (no bone across the floor), rooted at its hips, and as tall
    as the canonical one (the file is in centimetres, Z up)."""
    client = create_app(long_walk_build(tmp_path_factory)).test_client()
    clip = client.get("/api/clips").json["rows"][0]
    assert clip["duration"] == pytest.approx(37.0) and clip["source_path"].endswith("dataset-1_walk_long_001.bvh")
    r = client.get(f"/api/clip/{clip['seq_id']}/review").json
    src, can = r["source"], r["canonical"]
    sp = np.array(src["positions"]).reshape(src["n_frames"], src["n_points"], 3)
    cp = np.array(can["positions"]).reshape(can["n_frames"], can["n_points"], 3)
    assert src["n_points"] == len(src["points"]) and src["points"][src["root"]] == "Hips"
    assert any("joint_Root" in n and "not drawn" in n for n in r["notes"])
    lengths = [np.linalg.norm(sp[:, a] - sp[:, b], axis=-1).max() for a, b in src["bones"]]
    assert max(lengths) < 0.7, "no bone longer than a thigh"
    assert np.ptp(sp[:, src["root"], 2]) > 30  # the hips walk the whole way
    assert np.ptp(sp[0, :, 1]) == pytest.approx(np.ptp(cp[0, :, 1]), rel=0.15)  # both figures one size
    assert can["points"][0] == "Hips" and len(can["points"]) == can["n_points"]
    assert r["errors"]["all"]["median"] < 5


def test_a_review_is_refused_when_the_source_is_changed_or_gone(tmp_path, sample_corpus):
    source = sorted((sample_corpus / "bvh").glob("wave_*.bvh"))[0]
    out, copy = one_file_build(tmp_path, source)
    client = create_app(out).test_client()
    clip = client.get("/api/clips").json["rows"][0]["seq_id"]
    assert client.get(f"/api/clip/{clip}/review").status_code == 200
    original = copy.read_bytes()
    copy.write_bytes(original + b"\n")  # one more byte: another file
    r = client.get(f"/api/clip/{clip}/review")
    assert r.status_code == 409 and r.json["kind"] == "changed" and "changed since the build" in r.json["detail"]
    copy.unlink()
    r = client.get(f"/api/clip/{clip}/review")
    assert r.status_code == 409 and r.json["kind"] == "gone"
    copy.write_bytes(original)
    assert client.get(f"/api/clip/{clip}/review").status_code == 200


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*") if p.is_file()}


HOSTILE_GETS = [
    "/api/clip/..%2F..%2Fmanifest.json",
    "/api/clip/../../manifest.json",
    "/api/clip/%2e%2e%2fmanifest.json/motion",
    "/api/clip/0123456789abcdef0123",  # well formed, not in the build
    "/api/clip/x'%20OR%20'1'='1/review",
    "/api/clips?sort=label;DROP%20TABLE%20clips",
    "/api/clips?order=sideways",
    "/api/clips?size=100000",
    "/api/clips?page=-1",
    "/api/clips?min_s=nan",
    "/api/clips?path=/etc/passwd",
    "/api/clips?q=" + "x" * 1000,
    "/api/motion",
    "/api/facets?label=" + "x" * 1000,
    "/api/clips?has=x'%20OR%20'1'='1",
    "/api/motion?" + "&".join(f"id={i:020x}" for i in range(9)),
    "/api/runs/0",
    "/api/runs/0/figures/0",
    "/static/../manifest.json",
    "/static/%2e%2e/%2e%2e/manifest.json",
    "/vendor/three/../../package.json",
    "/vendor/three/package.json",
    "/manifest.json",
    "/shards",
]


def test_hostile_requests_get_4xx_and_touch_nothing(client, viewer_build, rows):
    before = snapshot(viewer_build)
    for url in HOSTILE_GETS:
        r = client.get(url)
        assert 400 <= r.status_code < 500, (url, r.status_code)
        assert r.is_json and "error" in r.json, url
        assert b"schema_version" not in r.data  # nothing of the build's files comes back
    assert client.post("/api/clips", data=b"x" * 100_000).status_code in (405, 413)
    assert client.delete(f"/api/clip/{rows[0]['seq_id']}").status_code == 405
    assert client.put("/api/info", json={}).status_code == 405
    # a quote in a filter value is a value: no clip has that label, and the table is whole after
    assert client.get("/api/clips?label=x'%20OR%20'1'='1").json["total"] == 0
    assert client.get("/api/clips?label=walk')%20OR%20('1'='1").json["total"] == 0
    assert client.get("/api/clips").json["total"] == len(rows)
    assert snapshot(viewer_build) == before
    assert not (Path(os.getcwd()) / "manifest.json").exists()


def test_the_review_of_another_format_draws_its_body_points(tmp_path, sample_corpus):
    source = sorted((sample_corpus / "ntu").glob("*.skeleton"))[0]
    out, _ = one_file_build(tmp_path, source)
    client = create_app(out).test_client()
    clip = client.get("/api/clips").json["rows"][0]
    r = client.get(f"/api/clip/{clip['seq_id']}/review")
    assert r.status_code == 200, r.json
    src, err = r.json["source"], r.json["errors"]
    assert "ntu body points" in src["title"] and src["fps"] == pytest.approx(30.0)
    assert len(err["mean"]) == clip["n_frames"] and err["all"]["median"] < 5
    assert r.json["source_info"]["mapping"] is None and len(src["bones"]) >= 14


def test_downloads_are_the_files_the_exports_write(client, viewer_build, rows, tmp_path):
    from animgan import cli

    real = next(r for r in rows if r["kind"] == "real")
    for kind, command in (("glb", "export-gltf"), ("bvh", "export-bvh")):
        r = client.get(f"/api/clip/{real['seq_id']}/download.{kind}")
        assert r.status_code == 200 and f"{real['seq_id']}.{kind}" in r.headers["Content-Disposition"]
        exported = tmp_path / f"clip.{kind}"
        assert cli.main([command, str(viewer_build), "--id", real["seq_id"], "-o", str(exported)]) == 0
        assert r.data == exported.read_bytes(), kind
    assert client.get(f"/api/clip/{real['seq_id']}/download.fbx").status_code == 404
    assert client.get("/api/clip/not-a-clip/download.glb").status_code == 404
