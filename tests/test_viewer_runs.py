"""Runs in the viewer (`animgan view OUT --run RUN`): tiny STC-GAN and C-GAN runs on the sample
build; their curves and figures (an evaluation report's too), clips generated on demand from the
checkpoint beside their reference (cached, seeded), refused requests, and the runs tab in the browser."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from animgan.web.viewer.app import create_app  # noqa: E402
from animgan.web.viewer.runs import NotARun, open_run  # noqa: E402
from animgan.web.viewer.table import Query  # noqa: E402
from tests.browser import canvas_pixels, chrome, figure_pixels, serving, wait_for  # noqa: E402
from tests.test_viewer_builds import sample_build  # noqa: E402
from tests.train_settings import TINY  # noqa: E402


@pytest.fixture(scope="module")
def viewer_build(tmp_path_factory, sample_corpus) -> Path:
    return sample_build(tmp_path_factory, sample_corpus)


@pytest.fixture(scope="module")
def runs(viewer_build, tmp_path_factory) -> list[Path]:
    from animgan.model.train import train

    folder = tmp_path_factory.mktemp("viewer_runs")
    stc, cgan = folder / "stc", folder / "cgan"
    train(viewer_build, stc, "stc", epochs=2, seed=0, **TINY)
    train(viewer_build, cgan, "cgan", epochs=1, seed=0, **TINY)
    # an evaluation report inside the STC run folder (what `animgan evaluate -o RUN/report` writes)
    report = stc / "report"
    report.mkdir()
    shutil.copy(stc / "loss_curves.png", report / "metrics.png")
    (report / "results.json").write_text(json.dumps({"verdict": {"text": "**STC-GAN beats C-GAN** (test)"}}))
    outside = folder / "elsewhere.png"
    shutil.copy(stc / "loss_curves.png", outside)
    (report / "clips.png").symlink_to(outside)  # a link out of the run: never listed, never served
    return [stc, cgan]


@pytest.fixture(scope="module")
def app(viewer_build, runs):
    return create_app(viewer_build, runs)


def reference(app) -> str:
    return app.extensions["animgan_catalogue"].query(Query(filters={"kind": ("real",)}, size=1)).rows[0]["seq_id"]


def test_runs_list_their_curves_and_figures(app, runs):
    c = app.test_client()
    info = c.get("/api/info").json["runs"]
    assert [r["model"] for r in info] == ["stc", "cgan"] and info[0]["title"].startswith("STC-GAN")
    r = c.get("/api/runs/0").json
    assert [f["title"] for f in r["figures"]] == ["loss curves", "evaluation: metrics (report)"]
    assert r["verdicts"] == ["**STC-GAN beats C-GAN** (test)"]
    g = r["curves"]["groups"]
    assert {"loss_g_adv", "loss_st"} <= set(g["generator"]) and "loss_d" in g["discriminator"]
    assert len(r["curves"]["step"]) == len(g["generator"]["loss_st"]) > 0
    png = c.get("/api/runs/0/figures/1")
    assert png.status_code == 200 and png.mimetype == "image/png" and png.data[:4] == b"\x89PNG"
    assert "loss_st" not in c.get("/api/runs/1").json["curves"]["groups"]["generator"]  # the C-GAN has no L_ST
    with pytest.raises(NotARun):
        open_run(runs[0] / "report")


def test_generated_clips_stand_beside_their_reference(app):
    c = app.test_client()
    ref = reference(app)
    frames = c.get(f"/api/clip/{ref}").json["n_frames"]
    r = c.post("/api/runs/0/generate", json={"reference": ref, "n": 2, "seed": 3})
    assert r.status_code == 200, r.json
    clips = r.json["clips"]
    assert [x["title"].split(" ·")[0] for x in clips] == [
        "reference",
        "STC-GAN sample 1 (seed 3)",
        "STC-GAN sample 2 (seed 3)",
    ]
    assert all(x["n_frames"] == frames for x in clips)
    a, b = (np.array(x["positions"]) for x in clips[1:])
    assert not np.allclose(a, b)  # two samples, two motions
    again = c.post("/api/runs/0/generate", json={"reference": ref, "n": 2, "seed": 3}).json["clips"]
    assert again == clips  # the same request: the same (cached) clips
    other = c.post("/api/runs/0/generate", json={"reference": ref, "n": 2, "seed": 4}).json["clips"]
    assert other[1]["positions"] != clips[1]["positions"]
    cg = c.post("/api/runs/1/generate", json={"reference": ref, "n": 1})
    assert cg.status_code == 200 and cg.json["clips"][1]["title"].startswith("C-GAN sample 1")


@pytest.mark.parametrize(
    "body, status",
    [
        (None, 400),
        ({"reference": 1}, 400),
        ({"reference": "x", "n": 0}, 400),
        ({"reference": "x", "n": 7}, 400),
        ({"reference": "x", "seed": -1}, 400),
        ({"reference": "x", "path": "/etc/passwd"}, 400),
        ({"reference": "../../last.pt"}, 400),
        ({"reference": "0123456789abcdef0123"}, 404),
    ],
)
def test_bad_generation_requests_are_refused(app, body, status):
    r = app.test_client().post("/api/runs/0/generate", json=body)
    assert r.status_code == status and "error" in r.json


def test_oversized_bodies_and_unknown_runs_or_figures(app):
    c = app.test_client()
    huge = {"reference": reference(app), "pad": "x" * (70 * 1024)}
    assert c.post("/api/runs/0/generate", data=json.dumps(huge), content_type="application/json").status_code == 413
    for url in ("/api/runs/2", "/api/runs/-1", "/api/runs/0/figures/9", "/api/runs/0/figures/..%2F..%2Flast.pt"):
        assert c.get(url).status_code == 404, url
    assert c.post("/api/runs/5/generate", json={"reference": reference(app)}).status_code == 404


def test_the_runs_tab_draws_curves_and_generated_clips(app, tmp_path):
    from selenium.webdriver.common.by import By

    ref = reference(app)
    with serving(app) as url, chrome(tmp_path) as d:
        d.get(f"{url}/#clip={ref}")
        wait_for(d, "(document.body.dataset.stage || '').startsWith('clip:')")
        d.find_element(By.ID, "runs-tab-button").click()
        wait_for(d, "document.getElementById('curve-0') !== null")
        assert figure_pixels(canvas_pixels(d, "#curve-0")).sum() > 100, "no curve drawn"
        assert len(d.find_elements(By.CSS_SELECTOR, ".figures img")) == 2
        d.find_element(By.ID, "generate").click()
        wait_for(d, "document.body.dataset.generated === '4'", timeout=120)  # the reference and 3 samples
        assert len(d.find_elements(By.CSS_SELECTOR, "#gen-player .player-legend-item")) == 4
        d.execute_script("window.viewer.genPlayer.pause(); window.viewer.genPlayer.seek(1.0)")
        assert figure_pixels(canvas_pixels(d, "#gen-player canvas")).sum() > 400
