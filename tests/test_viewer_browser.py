"""The viewer in a real browser (headless chromium, tests/browser.py) on the sample build: the table
lists the build, a filter narrows it, a clip plays (a skeleton on the canvas that moves between two
frames), clips play together, lineage links lead to the parent, and a BVH clip's review draws both
skeletons (overlaid, then side by side) with the bone-direction error plotted under them.  Then
what researchers and animators expect: the stage and the details follow the filters, the menus
count under the other filters, a 5 fps clip is drawn between its frames, the review compares the
two figures at one instant, and on a 37 s Bandai-style walk Fit keeps every joint in view."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest

from animgan.schemas import manifest as mf
from animgan.web.viewer.app import create_app
from tests.browser import canvas_pixels, chrome, figure_pixels, serving, wait_for
from tests.test_viewer_api import long_walk_build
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


@pytest.fixture(scope="module")
def long_walk(tmp_path_factory):
    """The 37 s walk's build, served beside the sample build (the same chromium visits both)."""
    out = long_walk_build(tmp_path_factory)
    app = create_app(out)
    with serving(app) as url:
        yield app, url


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
    # the details list the clips played, not the one picked before
    listed = d.execute_script(
        "return [...document.querySelectorAll('#details [data-together]')].map(e => e.dataset.together)"
    )
    assert listed == shown[:2] and d.execute_script("return window.viewer.state.current") is None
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


def _open_review(browser, app, label: str, tag: str) -> dict:
    """The first real clip with `label` opened in the viewer (a fresh page: `tag` in its query
    string), its review asked for; -> the clip's row."""
    from selenium.webdriver.common.by import By

    from animgan.web.viewer.table import Query

    cat = app.extensions["animgan_catalogue"]
    clip = cat.query(Query(filters={"kind": ("real",), "label": (label,)}, size=1)).rows[0]
    d, url = browser
    d.get(f"{url}/?{tag}#clip={clip['seq_id']}")
    stage(d, "clip:" + clip["seq_id"])
    d.find_element(By.ID, "review-button").click()
    return clip


def test_the_review_draws_both_skeletons_and_the_error(browser, app):
    from selenium.webdriver.common.by import By

    clip = _open_review(browser, app, "run", "review")
    d = browser[0]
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
    readout = d.find_element(By.ID, "error-readout").text  # a frame, or an instant between two
    assert re.match(r"(frame \d+|[\d.]+ s \(between frames \d+ and \d+\)): mean [\d.]+°", readout), readout

    d.find_element(By.CSS_SELECTOR, "#review-modes button[data-layout=side]").click()
    wait_for(d, "window.viewer.player.layout === 'side'")
    img = player_at(d, 1.0)
    assert blue(img).sum() > 300 and orange(img).sum() > 100
    side_gap = abs(np.nonzero(blue(img))[1].mean() - np.nonzero(orange(img))[1].mean())
    assert side_gap > overlay_gap + 40, (overlay_gap, side_gap)


# ------------------------------------------------------------------ what the issue asked for
def options(d, col: str) -> dict[str, int]:
    """A filter menu's values and the counts it shows."""
    return d.execute_script(
        f"return Object.fromEntries([...document.querySelector('select[data-filter={col}]').options]"
        ".map(o => [o.value, +o.dataset.count]))"
    )


def pick_filter(d, col: str, value: str) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    loaded = d.execute_script("return document.body.dataset.tableLoaded")
    Select(d.find_element(By.CSS_SELECTOR, f"select[data-filter={col}]")).select_by_value(value)
    wait_for(d, f"document.body.dataset.tableLoaded !== {loaded!r}")


def test_the_stage_and_the_menus_follow_the_filters(browser, app):
    from selenium.webdriver.common.by import By

    d, url = browser
    d.get(url + "/")
    wait_for(d, "document.body.dataset.ready === '1'")
    stage(d, "clip:")
    # a clip that no walk filter keeps on the stage (the issue's `jump / energetic`)
    jump = d.execute_script("return window.viewer.state.rows.find(r => r.label === 'jump' && r.kind === 'real').seq_id")
    d.find_element(By.CSS_SELECTOR, f"tr[data-id='{jump}'] td.c-label").click()
    stage(d, "clip:" + jump)

    pick_filter(d, "label", "walk")
    shown = rows_shown(d)
    assert stage(d, "clip:" + shown[0])  # the first walk took the jump's place, on the player and in the details
    assert d.execute_script("return window.viewer.state.current.label") == "walk"
    assert d.execute_script("return window.viewer.player.clips[0].seq_id") == shown[0]
    assert shown[0] in d.find_element(By.ID, "details").text
    assert d.find_element(By.CSS_SELECTOR, f"tr[data-id='{shown[0]}']").get_attribute("class") == "current"

    # each menu counts what picking its values shows, under the other filters
    total = len(shown)
    assert options(d, "label")["walk"] == total
    kinds = options(d, "kind")
    cells = d.execute_script("return window.viewer.state.rows.map(r => r.kind)")
    assert kinds["*"] == total and all(kinds[k] == cells.count(k) for k in kinds if k != "*")
    assert options(d, "label")["run"] > 0  # the label menu's own filter is left out of its counts
    narrow = next(k for k, n in kinds.items() if k != "*" and 0 < n < total)
    pick_filter(d, "kind", narrow)
    narrowed = len(rows_shown(d))
    assert options(d, "label")["walk"] == narrowed == kinds[narrow] and options(d, "kind")[narrow] == narrowed

    # a clip on the stage that the new filters still keep stays there
    on_stage = d.execute_script("return window.viewer.state.stageIds[0]")
    assert on_stage in rows_shown(d) or stage(d, "clip:" + rows_shown(d)[0])

    # nothing left: the stage and the details are cleared; rows again: the first one is shown
    loaded = d.execute_script("return document.body.dataset.tableLoaded")
    d.find_element(By.ID, "search").send_keys("no-such-word")
    wait_for(d, f"document.body.dataset.tableLoaded !== {loaded!r}")
    assert stage(d, "empty") and "No clip matches" in d.find_element(By.ID, "details").text
    assert d.execute_script("return window.viewer.player.clips.length") == 0
    d.find_element(By.ID, "reset-filters").click()
    wait_for(d, "window.viewer.state.rows.length > 0")
    assert stage(d, "clip:") == "clip:" + rows_shown(d)[0]

    # the File column: the file's name, its path in the tooltip
    paths = d.execute_script(
        "return [...document.querySelectorAll('#table-body td.c-source_path .path')].map(e => [e.textContent, e.title])"
    )
    rows = d.execute_script("return window.viewer.state.rows.map(r => r.source_path)")
    assert [p[0] for p in paths] == [r.replace("\\", "/").split("/")[-1] for r in rows]
    assert all(title.startswith(full) for (_, title), full in zip(paths, rows))


SEGMENT_LENGTHS = """
const p = window.viewer.player, i = arguments[0], x = p.points(i), c = p.clips[i];
return c.bones.map(([a, b]) => Math.hypot(x[a*3] - x[b*3], x[a*3+1] - x[b*3+1], x[a*3+2] - x[b*3+2]));
"""


def test_a_low_rate_clip_is_drawn_between_its_frames(browser, app):
    from selenium.webdriver.common.by import By

    d, url = browser
    d.get(url + "/")
    wait_for(d, "document.body.dataset.ready === '1'")
    stage(d, "clip:")
    smooth = d.find_element(By.CSS_SELECTOR, "#player .player-smooth")
    assert smooth.get_attribute("aria-pressed") == "true"  # on by default for a 5 fps clip
    c = d.execute_script("const c = window.viewer.player.clips[0]; return [c.fps, c.n_points, c.n_frames]")
    fps, n, frames = c
    k = frames // 2
    pos = np.array(d.execute_script("return window.viewer.player.clips[0].positions")).reshape(frames, n, 3)
    bones = d.execute_script("return window.viewer.player.clips[0].bones")
    d.execute_script(f"const p = window.viewer.player; p.pause(); p.seek({(k + 0.5) / fps})")
    mid = np.array(d.execute_script("return window.viewer.player.points(0)")).reshape(n, 3)
    assert np.abs(mid - pos[k]).max() > 1e-3 and np.abs(mid - pos[k + 1]).max() > 1e-3  # neither frame held
    lengths = np.array(d.execute_script(SEGMENT_LENGTHS, 0))
    want = np.array([np.linalg.norm(pos[k, a] - pos[k, b]) for a, b in bones])
    assert np.allclose(lengths, want, atol=2e-3), "slerped bones keep their lengths"
    assert np.allclose(mid[0], (pos[k, 0] + pos[k + 1, 0]) / 2, atol=1e-6)  # the root moves straight
    smooth.click()  # off: each recorded frame held
    assert smooth.get_attribute("aria-pressed") == "false"
    held = np.array(d.execute_script("return window.viewer.player.points(0)")).reshape(n, 3)
    assert np.allclose(held, pos[k], atol=1e-6)


def bone_error(can: np.ndarray, src: np.ndarray, pairs: list[tuple[int, int, int, int]]) -> float:
    """Mean angle in degrees between the canonical bones and the source's (already aligned)."""
    out = []
    for ca, cb, sa, sb in pairs:
        u, v = can[cb] - can[ca], src[sb] - src[sa]
        out.append(np.degrees(np.arctan2(np.linalg.norm(np.cross(u, v)), u @ v)))
    return float(np.mean(out))


def test_the_review_compares_the_figures_at_one_instant(browser, app):
    from selenium.webdriver.common.by import By

    _open_review(browser, app, "walk", "matched")
    d = browser[0]
    stage(d, "review:")
    r = d.execute_script("return window.viewer.state.review")
    can, src = r["canonical"], r["source"]
    cp = np.array(can["positions"]).reshape(can["n_frames"], can["n_points"], 3)
    sp = np.array(src["positions"]).reshape(src["n_frames"], src["n_points"], 3)
    ci = {n: k for k, n in enumerate(can["points"])}
    si = {n: k for k, n in enumerate(src["points"]) if n}
    pairs = [
        (ci[a], ci[b], si[a], si[b])
        for a, b in (x["bone"].split("->") for x in r["errors"]["bones"])
        if a in si and b in si
    ]
    assert len(pairs) >= 10
    drawn, held = [], []
    for k in range(2, min(12, can["n_frames"] - 1)):
        t = (k + 0.5) / can["fps"]  # halfway between two clip frames
        d.execute_script(f"const p = window.viewer.player; p.pause(); p.seek({t})")
        tau = d.execute_script("return window.viewer.player.instant()")
        j = (tau - src["start"]) * src["fps"]
        assert abs(j - round(j)) < 1e-6 and abs(tau - t) <= 0.5 / src["fps"] + 1e-9  # the source frame's instant
        c = np.array(d.execute_script("return window.viewer.player.points(0)")).reshape(-1, 3)
        s = np.array(d.execute_script("return window.viewer.player.points(1)")).reshape(-1, 3)
        drawn.append(bone_error(c, s, pairs))
        assert np.linalg.norm(c[ci["Hips"]] - s[src["root"]]) < 0.05, "the overlay is not offset"
        page = d.execute_script("return window.viewer.overlayError()")
        assert page["mean"] == pytest.approx(drawn[-1], abs=1e-3)  # what the readout says
        held.append(bone_error(cp[k], sp[int(round(j))], pairs))  # the old view: the 5 fps frame held
    assert "between frames" in d.find_element(By.ID, "error-readout").text
    # halfway between 5 fps frames the slerped clip still differs from the source by what 5 fps
    # cannot hold (a few degrees on a walk), but by far less than the held frame did
    assert np.median(drawn) < 6.0 and np.mean(drawn) < 0.6 * np.mean(held), (drawn, held)

    # playing, the figures stay at one instant
    d.execute_script("window.viewer.player.play()")
    times = set()
    for _ in range(5):
        time.sleep(0.3)
        t, e = d.execute_script("const p = window.viewer.player; return [p.time, window.viewer.overlayError()]")
        times.add(t)
        assert e["mean"] < 8.0, (t, e)
    assert len(times) > 1, "it played"
    # Smooth off: the clip's frame held, the source at that very instant
    d.find_element(By.CSS_SELECTOR, "#player .player-smooth").click()
    d.execute_script(f"const p = window.viewer.player; p.pause(); p.seek({4.5 / can['fps']})")
    assert d.execute_script("return window.viewer.player.instant()") == pytest.approx(4 / can["fps"])
    assert d.execute_script("return window.viewer.overlayError()")["mean"] < 4.0


PROJECT = """
// every joint of every frame of every figure through the camera: [outside, total, width, height, spans]
const p = window.viewer.player, cam = p.camera;
cam.updateMatrixWorld();
const V = cam.matrixWorldInverse.elements, P = cam.projectionMatrix.elements;
const mul = (m, x, y, z, w) => [0, 1, 2, 3].map((r) => m[r] * x + m[4 + r] * y + m[8 + r] * z + m[12 + r] * w);
let outside = 0, total = 0;
const spans = p.figures.map((f) => {
  const c = f.clip, g = f.group.position, xs = c.positions;
  let lo = Infinity, hi = -Infinity;
  for (let k = 0; k < xs.length; k += 3) {
    const e = mul(V, xs[k] + g.x, xs[k + 1] + g.y, xs[k + 2] + g.z, 1);
    const q = mul(P, ...e);
    const x = q[0] / q[3], y = q[1] / q[3];
    total += 1;
    if (!(q[3] > 0 && Math.abs(x) <= 1 && Math.abs(y) <= 1)) outside += 1;
    if (k < c.n_points * 3) { lo = Math.min(lo, y); hi = Math.max(hi, y); } // frame 0's height on screen
  }
  return hi - lo;
});
return [outside, total, spans];
"""


PROJECT_NOW = """
// how many of figure i's points as drawn now fall outside the view
const p = window.viewer.player, cam = p.camera, x = p.points(arguments[0]);
cam.updateMatrixWorld();
let outside = 0;
for (let k = 0; k < x.length; k += 3) {
  const v = { x: x[k], y: x[k + 1], z: x[k + 2] };
  const q = [v.x, v.y, v.z];
  const e = cam.matrixWorldInverse.elements, P = cam.projectionMatrix.elements;
  const c = [0, 1, 2, 3].map((r) => e[r] * q[0] + e[4 + r] * q[1] + e[8 + r] * q[2] + e[12 + r]);
  const s = [0, 1, 3].map((r) => P[r] * c[0] + P[4 + r] * c[1] + P[8 + r] * c[2] + P[12 + r] * c[3]);
  if (!(s[2] > 0 && Math.abs(s[0] / s[2]) <= 1 && Math.abs(s[1] / s[2]) <= 1)) outside += 1;
}
return outside;
"""


def test_fit_keeps_every_joint_of_a_long_walk_in_view(browser, long_walk):
    from selenium.webdriver.common.by import By

    from animgan.web.viewer.table import Query

    app, url = long_walk
    d, _ = browser
    clip = app.extensions["animgan_catalogue"].query(Query()).rows[0]
    d.get(f"{url}/#clip={clip['seq_id']}")
    stage(d, "clip:" + clip["seq_id"])
    d.find_element(By.ID, "review-button").click()
    stage(d, "review:")
    # the walk leaves a 3 m box: the camera follows the figures (the hips, not the rig's root),
    # which stay in view along the way while the whole clip does not fit that view
    assert d.execute_script("return window.viewer.player.followOn") is True
    for t in (0.0, 18.5, 37.0):
        d.execute_script(f"const p = window.viewer.player; p.pause(); p.seek({t})")
        for i in (0, 1):
            now = d.execute_script(PROJECT_NOW, i)
            assert now == 0, (t, i, now)
    d.execute_script("window.viewer.player.seek(0)")
    assert d.execute_script(PROJECT)[0] > 0  # from the start, the rest of the walk leaves the view
    for layout in ("overlay", "side"):
        d.find_element(By.CSS_SELECTOR, f"#review-modes button[data-layout={layout}]").click()
        wait_for(d, f"window.viewer.player.layout === {layout!r}")
        d.find_element(By.CSS_SELECTOR, "#player .player-reset").click()  # Fit
        outside, total, spans = d.execute_script(PROJECT)
        assert total > 185 * 40 and outside == 0, (layout, outside, total)
        assert 0.75 < spans[0] / spans[1] < 1.33, spans  # the source as tall as the clip's figure
        duration = d.execute_script("return window.viewer.player.duration")
        for t in (0.0, duration):  # both figures drawn at both ends of the walk (not fogged out)
            img = player_at(d, t)
            assert blue(img).sum() > 10 and orange(img).sum() > 5, (layout, t)
        # the source's longest bone as drawn: no root drawn as a bone across the floor
        assert max(d.execute_script(SEGMENT_LENGTHS, 1)) < 0.7
