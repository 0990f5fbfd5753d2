"""A scripted rater in the real browser (headless chromium, tests/browser.py) opens their invite
link (the page without one rates nothing) and rates a whole 6-reference study by clicking the scores (pointer clicks and a key on a few, the buttons' click
events dispatched in the page on the rest: each WebDriver command waits on the busy software
renderer), leaving half-way and coming back by the page's address alone; the page draws both figures and plays them; every click is stored as shown; `animgan study report` computes the MOS of exactly the
stored answers."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("flask")

from test_study_setup import N_REFS, base_study, fresh_copy, token_of  # noqa: E402

from animgan.cli import main  # noqa: E402
from animgan.web.study import design  # noqa: E402
from animgan.web.study.app import create_app  # noqa: E402
from tests.browser import canvas_pixels, chrome, figure_pixels, serving, wait_for  # noqa: E402


@pytest.fixture(scope="module")
def study_base(sample_corpus, tmp_path_factory):
    return base_study(sample_corpus, tmp_path_factory)


def showing(k: int) -> str:
    return f"document.body.dataset.state === 'rating' && document.getElementById('rating').dataset.position === '{k}'"


CLICK_WHEN_SHOWN = """
const [k, score, done] = arguments;
const rating = document.getElementById("rating");
const go = () => {
  if (document.body.dataset.state !== "rating" || rating.dataset.position !== String(k)) return setTimeout(go, 20);
  const shown = [rating.dataset.clip, document.getElementById("progress-text").textContent];
  document.querySelector(`button.score[data-score="${score}"]`).click();
  done(shown);
};
go();
"""


def assert_both_figures_drawn(d) -> None:
    d.execute_script("window.scrollTo(0, 0)")
    fig = figure_pixels(canvas_pixels(d, "#player canvas"))
    half = fig.shape[1] // 2
    # the reference (left) and the motion to rate (right) are both drawn
    assert fig[:, :half].sum() > 200 and fig[:, half:].sum() > 200, (fig[:, :half].sum(), fig[:, half:].sum())
    frame = "return document.querySelector('.player-frame').textContent"
    first = d.execute_script(frame)
    wait_for(d, f"document.querySelector('.player-frame').textContent !== {first!r}")  # it plays


def test_a_rater_completes_the_study_in_the_browser(study_base, tmp_path):
    from selenium.webdriver.common.by import By

    study_dir = fresh_copy(study_base, tmp_path / "study")
    total = 3 * N_REFS
    clicked = []  # (position, clip shown, score)
    with serving(create_app(study_dir)) as url, chrome(tmp_path) as d:  # the browser quits first
        d.set_script_timeout(60)
        d.get(url + "/")  # no link: nothing to rate
        wait_for(d, "document.body.dataset.state === 'uninvited'")
        assert d.find_element(By.ID, "start-button").get_attribute("disabled")
        d.get(url + "/#token=" + token_of(study_dir, "Ada L."))
        wait_for(d, "document.body.dataset.state === 'start'")
        assert "token" not in d.current_url  # out of the address bar, kept in the browser
        assert d.find_element(By.ID, "name").get_attribute("value") == "Ada L."  # the link's name
        d.find_element(By.ID, "start-button").click()
        for k in range(total):
            if k == 7:  # leave and come back by the page alone: the browser kept the link's token
                d.get(url + "/")
                wait_for(d, "document.body.dataset.state === 'start'")
                assert d.find_element(By.ID, "name").get_attribute("value") == "Ada L."
                d.find_element(By.ID, "start-button").click()
            score = 1 + (3 * k) % 5
            if k in (0, 1, 4, 8, total - 1):
                wait_for(d, showing(k))
                shown = (
                    d.find_element(By.ID, "rating").get_attribute("data-clip"),
                    d.find_element(By.ID, "progress-text").text,
                )
                if k == 1:
                    assert_both_figures_drawn(d)
                if k == 4:  # the keys answer too
                    d.find_element(By.TAG_NAME, "body").send_keys(str(score))
                else:  # a real pointer click (2 s each while the software renderer draws the loop)
                    d.find_element(By.CSS_SELECTOR, f"button.score[data-score='{score}']").click()
            else:  # the same button's click event, dispatched in the page: one round trip, not six
                shown = tuple(d.execute_async_script(CLICK_WHEN_SHOWN, k, score))
            assert shown[1] == f"{k} of {total} rated"
            clicked.append((k, shown[0], score))
        wait_for(d, "document.body.dataset.state === 'done'")
        assert d.find_element(By.ID, "progress-text").text == f"{total} of {total} rated"
        assert not d.find_element(By.ID, "done").get_attribute("hidden")

    with sqlite3.connect(study_dir / "answers.sqlite") as db:
        stored = db.execute(
            "SELECT position, clip, score, rater, reference, method FROM answers ORDER BY position"
        ).fetchall()
        by_method = dict(
            (
                (m, (avg, n))
                for m, avg, n in db.execute("SELECT method, AVG(score), COUNT(*) FROM answers GROUP BY method")
            )
        )
    assert [r[:3] for r in stored] == clicked  # every click, as shown, and nothing else
    study = design.load(study_dir)
    assert [(t.position, t.candidate.clip) for t in study.trials(0)] == [(k, c) for k, c, _ in clicked]
    assert {r[3] for r in stored} == {"Ada L."}
    assert all(study.candidate(c)[1].method == m for _, c, _, _, _, m in stored)

    assert main(["study", "report", str(study_dir)]) == 0
    res = json.loads((study_dir / "report" / "results.json").read_text())
    for m in design.METHODS:
        avg, n = by_method[m]
        assert res["mos"][m]["mean"] == pytest.approx(avg, abs=1e-12) and res["mos"][m]["answers"] == n == N_REFS
        assert res["mos"][m]["lo"] <= avg <= res["mos"][m]["hi"]
    hand = np.mean([s for _, _, s in clicked])
    assert np.mean([res["mos"][m]["mean"] for m in design.METHODS]) == pytest.approx(hand)  # 6 answers each
    assert res["n_raters"] == 1 and res["raters_complete"] == 1 and res["n_answers"] == total
