"""A scripted rater in the real browser (headless chromium, tests/browser.py) opens their invite
link (the page without one rates nothing) and rates a whole 6-reference study on both questions,
similarity to the reference and quality (pointer clicks and keys on a few, the labels' and save
button's click events dispatched in the page on the rest: each WebDriver command waits on the busy
software renderer), leaving half-way and coming back by the page's address alone; one answer alone
saves nothing, a choice can be changed until saved; the page draws both figures and plays them;
every pair of answers is stored as shown; `animgan study report` computes each question's MOS of
exactly the stored answers."""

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


def scores_at(k: int) -> tuple[int, int]:
    """The scripted rater's (similarity, quality) at position k: two patterns, rarely the same."""
    return 1 + (3 * k) % 5, 1 + (2 * k + 1) % 5


CLICK_WHEN_SHOWN = """
const [k, similarity, quality, done] = arguments;
const rating = document.getElementById("rating");
const go = () => {
  if (document.body.dataset.state !== "rating" || rating.dataset.position !== String(k)) return setTimeout(go, 20);
  const shown = [rating.dataset.clip, document.getElementById("progress-text").textContent];
  document.querySelector(`label[for="similarity-${similarity}"]`).click();
  document.querySelector(`label[for="quality-${quality}"]`).click();
  document.getElementById("save-button").click();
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


def _state(d) -> tuple:
    """(page state, position shown, question the keys answer, save enabled, message)."""
    return tuple(
        d.execute_script(
            "const r = document.getElementById('rating');"
            "return [document.body.dataset.state, r.dataset.position, r.dataset.active,"
            " !document.getElementById('save-button').disabled, document.getElementById('message').textContent]"
        )
    )


def _click(d, question: str, value: int) -> None:
    from selenium.webdriver.common.by import By

    d.find_element(By.CSS_SELECTOR, f"label[for='{question}-{value}']").click()  # a real pointer click


def _rate_by_pointer(d, k: int, sim: int, qual: int) -> None:
    """Both questions by pointer clicks; at k = 0, first that one answer alone saves nothing."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    assert _state(d)[2:4] == ("similarity", False)
    _click(d, "similarity", sim)
    if k == 0:
        assert _state(d)[:4] == ("rating", "0", "quality", False)  # the save button waits for both
        d.find_element(By.TAG_NAME, "body").send_keys(Keys.ENTER)
        assert _state(d) == ("rating", "0", "quality", False, "Answer both questions first.")
        _click(d, "similarity", 1 + sim % 5)  # changed before saving: the later click counts
        _click(d, "similarity", sim)
    _click(d, "quality", qual)
    assert _state(d)[3] is True
    d.find_element(By.ID, "save-button").click()


def _rate_by_keys(d, k: int, sim: int, qual: int) -> None:
    """Keys 1-5 answer the highlighted question (similarity, then quality); Enter saves."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    body = d.find_element(By.TAG_NAME, "body")
    body.send_keys(str(sim))
    assert _state(d)[2:4] == ("quality", False)
    body.send_keys(str(qual))
    assert _state(d)[2:4] == ("quality", True)
    body.send_keys(str(1 + qual % 5), str(qual))  # a second key corrects the last answer
    assert d.execute_script("return document.querySelector('input[name=quality]:checked').value") == str(qual)
    body.send_keys(Keys.ENTER)


def test_a_rater_completes_the_study_in_the_browser(study_base, tmp_path):
    from selenium.webdriver.common.by import By

    study_dir = fresh_copy(study_base, tmp_path / "study")
    total = 3 * N_REFS
    clicked = []  # (position, clip shown, similarity, quality)
    with serving(create_app(study_dir)) as url, chrome(tmp_path) as d:  # the browser quits first
        d.set_script_timeout(60)
        d.get(url + "/")  # no link: nothing to rate
        wait_for(d, "document.body.dataset.state === 'uninvited'")
        assert d.find_element(By.ID, "start-button").get_attribute("disabled")
        d.get(url + "/#token=" + token_of(study_dir, "Ada L."))
        wait_for(d, "document.body.dataset.state === 'start'")
        assert "token" not in d.current_url  # out of the address bar, kept in the browser
        assert d.find_element(By.ID, "name").get_attribute("value") == "Ada L."  # the link's name
        assert [e.text for e in d.find_elements(By.CSS_SELECTOR, "#start .question")] == [
            q.text for q in design.QUESTIONS
        ]
        d.find_element(By.ID, "start-button").click()
        for k in range(total):
            if k == 7:  # leave and come back by the page alone: the browser kept the link's token
                d.get(url + "/")
                wait_for(d, "document.body.dataset.state === 'start'")
                assert d.find_element(By.ID, "name").get_attribute("value") == "Ada L."
                d.find_element(By.ID, "start-button").click()
            sim, qual = scores_at(k)
            if k in (0, 1, 4, 8, total - 1):
                wait_for(d, showing(k))
                shown = (
                    d.find_element(By.ID, "rating").get_attribute("data-clip"),
                    d.find_element(By.ID, "progress-text").text,
                )
                if k == 1:
                    assert_both_figures_drawn(d)
                    legends = [e.text for e in d.find_elements(By.CSS_SELECTOR, "#rating legend")]
                    assert len(legends) == 2 and all(t.endswith(q.text) for t, q in zip(legends, design.QUESTIONS))
                if k == 4:  # the keys answer too
                    _rate_by_keys(d, k, sim, qual)
                else:  # real pointer clicks (2 s each while the software renderer draws the loop)
                    _rate_by_pointer(d, k, sim, qual)
            else:  # the same labels' and button's click events, dispatched in the page: one round trip
                shown = tuple(d.execute_async_script(CLICK_WHEN_SHOWN, k, sim, qual))
            assert shown[1] == f"{k} of {total} rated"
            clicked.append((k, shown[0], sim, qual))
        wait_for(d, "document.body.dataset.state === 'done'")
        assert d.find_element(By.ID, "progress-text").text == f"{total} of {total} rated"
        assert not d.find_element(By.ID, "done").get_attribute("hidden")

    with sqlite3.connect(study_dir / "answers.sqlite") as db:
        stored = db.execute(
            "SELECT position, clip, score, quality, rater, reference, method FROM answers ORDER BY position"
        ).fetchall()
        by_method = {
            (key, m): (avg, n)
            for key, column in (("similarity", "score"), ("quality", "quality"))
            for m, avg, n in db.execute(f"SELECT method, AVG({column}), COUNT({column}) FROM answers GROUP BY method")
        }
    assert [r[:4] for r in stored] == clicked  # every answer, both questions, as shown, and nothing else
    study = design.load(study_dir)
    assert [(t.position, t.candidate.clip) for t in study.trials(0)] == [(k, c) for k, c, _, _ in clicked]
    assert {r[4] for r in stored} == {"Ada L."}
    assert all(study.candidate(c)[1].method == m for _, c, _, _, _, _, m in stored)

    assert main(["study", "report", str(study_dir)]) == 0
    res = json.loads((study_dir / "report" / "results.json").read_text())
    for key, column in (("similarity", 2), ("quality", 3)):
        for m in design.METHODS:
            avg, n = by_method[key, m]
            got = res["questions"][key]["mos"][m]
            assert got["mean"] == pytest.approx(avg, abs=1e-12) and got["answers"] == n == N_REFS
            assert got["lo"] <= avg <= got["hi"]
        hand = np.mean([c[column] for c in clicked])
        assert np.mean([res["questions"][key]["mos"][m]["mean"] for m in design.METHODS]) == pytest.approx(hand)
    assert res["n_raters"] == 1 and res["raters_complete"] == 1 and res["n_answers"] == total
