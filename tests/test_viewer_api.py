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
