"""The viewer in a real browser (headless chromium, tests/browser.py) on the sample build: the table
lists the build, a filter narrows it, a clip plays (a skeleton on the canvas that moves between two
frames), clips play together, lineage links lead to the parent, and a BVH clip's review draws both
skeletons (overlaid, then side by side) with the bone-direction error plotted under them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from animgan.schemas import manifest as mf
from animgan.web.viewer.app import create_app
from tests.browser import canvas_pixels, chrome, figure_pixels, serving, wait_for
from tests.test_viewer_builds import sample_build


@pytest.fixture(scope="module")
def viewer_build(tmp_path_factory, sample_corpus) -> Path:
    return sample_build(tmp_path_factory, sample_corpus)


@pytest.fixture(scope="module")
def app(viewer_build):
    return create_app(viewer_build)


@pytest.fixture(scope="module")
def browser(tmp_path_factory, app):
    """One chromium and one server for the module's tests (a chromium start costs seconds)."""
    # the browser quits before the server closes: its open connections would hold the server
    with serving(app) as url, chrome(tmp_path_factory.mktemp("chrome")) as d:
        yield d, url


def stage(d, prefix: str) -> str:
    return wait_for(d, f"(document.body.dataset.stage || '').startsWith({prefix!r}) && document.body.dataset.stage")


def player_at(d, seconds: float, which: str = "player") -> np.ndarray:
    d.execute_script(f"const p = window.viewer.{which}; p.pause(); p.seek({seconds})")
    return canvas_pixels(d, "#player canvas" if which == "player" else "#gen-player canvas")


def blue(img: np.ndarray) -> np.ndarray:
    rgb = img.astype(int)
    return (rgb[..., 2] - rgb[..., 0] > 60) & (rgb[..., 2] > rgb[..., 1])


def orange(img: np.ndarray) -> np.ndarray:
    rgb = img.astype(int)
    return (rgb[..., 0] - rgb[..., 2] > 60) & (rgb[..., 0] > rgb[..., 1])


def rows_shown(d) -> list[str]:
    return d.execute_script("return [...document.querySelectorAll('#table-body tr')].map(r => r.dataset.id)")


def test_the_table_filters_and_a_clip_plays(browser, app, viewer_build):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    labels = mf.read_table(viewer_build, columns=["label"]).column("label").to_pylist()
    total = app.extensions["animgan_catalogue"].total
    d, url = browser
    d.get(url + "/")
    wait_for(d, "document.body.dataset.ready === '1'")
    assert len(rows_shown(d)) == total and f"of {total}" in d.find_element(By.ID, "page-line").text
    first = stage(d, "clip:")
    assert first == "clip:" + rows_shown(d)[0]

    loaded = d.execute_script("return document.body.dataset.tableLoaded")
    Select(d.find_element(By.CSS_SELECTOR, "select[data-filter=label]")).select_by_value("walk")
    wait_for(d, f"document.body.dataset.tableLoaded !== {loaded!r}")
    shown = rows_shown(d)
    cells = d.execute_script("return [...document.querySelectorAll('#table-body td.c-label')].map(c => c.textContent)")
    walks = labels.count("walk")  # the real ones; the stages' clips add theirs
    assert walks <= len(shown) < total and set(cells) == {"walk"}

    d.find_element(By.CSS_SELECTOR, f"tr[data-id='{shown[-1]}'] td.c-label").click()
    assert stage(d, "clip:" + shown[-1])
    assert d.execute_script("return window.viewer.state.current.label") == "walk"
    duration = d.execute_script("return window.viewer.player.duration")
    a, b = figure_pixels(player_at(d, 0)), figure_pixels(player_at(d, duration / 2))
    assert a.sum() > 300 and b.sum() > 300, "no skeleton drawn"
    assert (a ^ b).sum() > 150, "the skeleton did not move between two frames"
    d.execute_script("window.viewer.player.play()")
    t0 = d.execute_script("return window.viewer.player.time")
    wait_for(d, f"window.viewer.player.time !== {t0}")  # it plays by itself

    # two rows picked play together, side by side, in two colours
    for sid in shown[:2]:
        d.find_element(By.CSS_SELECTOR, f"tr[data-id='{sid}'] input.pick").click()
    d.find_element(By.ID, "play-together").click()
    assert stage(d, "together:") == "together:2"
    assert len(d.find_elements(By.CSS_SELECTOR, "#player .player-legend-item")) == 2
    img = player_at(d, 1.0)
    red = (img[..., 0].astype(int) - img[..., 2] > 60) & (img[..., 1] < 120)
    assert blue(img).sum() > 200 and red.sum() > 200


def test_lineage_links_lead_to_the_parent(browser, app):
    from selenium.webdriver.common.by import By

    cat = app.extensions["animgan_catalogue"]
    from animgan.web.viewer.table import Query

    child = cat.query(Query(filters={"kind": ("augmented",)}, size=1)).rows[0]
    d, url = browser
    d.get(f"{url}/?lineage#clip={child['seq_id']}")
    stage(d, "clip:" + child["seq_id"])
    details = d.find_element(By.ID, "details").text
    assert "made by" in details and child["operator"] in details
    assert not d.find_elements(By.ID, "review-button")  # a derived clip has no source of its own
    d.find_element(By.CSS_SELECTOR, f"#details a[data-goto='{child['derived_from'][0]}']").click()
    stage(d, "clip:" + child["derived_from"][0])
    assert child["seq_id"] in d.find_element(By.ID, "details").get_attribute("innerHTML")


def test_the_review_draws_both_skeletons_and_the_error(browser, app):
    from selenium.webdriver.common.by import By

    from animgan.web.viewer.table import Query

    cat = app.extensions["animgan_catalogue"]
    clip = cat.query(Query(filters={"kind": ("real",), "label": ("run",)}, size=1)).rows[0]
    d, url = browser
    d.get(f"{url}/?review#clip={clip['seq_id']}")
    stage(d, "clip:" + clip["seq_id"])
    d.find_element(By.ID, "review-button").click()
    assert stage(d, "review") == "review:" + clip["seq_id"]
    legend = [e.text for e in d.find_elements(By.CSS_SELECTOR, "#player .player-legend-item")]
    assert len(legend) == 2 and legend[0].startswith("canonical") and "BVH rig" in legend[1]
    img = player_at(d, 1.0)
    assert blue(img).sum() > 300 and orange(img).sum() > 150, "both skeletons drawn, overlaid"
    overlay_gap = abs(np.nonzero(blue(img))[1].mean() - np.nonzero(orange(img))[1].mean())

    chart = canvas_pixels(d, "#error-chart")
    assert blue(chart).sum() > 100 and orange(chart).sum() > 100, "mean and worst lines plotted"
    bones = d.find_elements(By.CSS_SELECTOR, "#bone-table tbody tr")
    assert len(bones) >= 10
    assert d.find_element(By.ID, "error-readout").text.startswith("frame ")

    d.find_element(By.CSS_SELECTOR, "#review-modes button[data-layout=side]").click()
    wait_for(d, "window.viewer.player.layout === 'side'")
    img = player_at(d, 1.0)
    assert blue(img).sum() > 300 and orange(img).sum() > 100
    side_gap = abs(np.nonzero(blue(img))[1].mean() - np.nonzero(orange(img))[1].mean())
    assert side_gap > overlay_gap + 40, (overlay_gap, side_gap)
