"""The rating page's screenshot for the docs: a 1280x800 PNG of `animgan study serve`'s page
mid-study, from headless chromium (tests/browser.py's), written to docs/images/study.png.

    .venv/bin/python tools/screenshot_study.py [--study STUDY] [--answer N] [-o docs/images/study.png]

Without --study a throw-away study is made from the sample corpus with tiny runs (about a minute
on 2 cores: the figures move, but not well).  The study is copied first, so its answers are
never touched; a scripted rater answers N clips through the page (both questions, then save) and
the shot shows the next with its first question answered, the second one waiting for its keys."""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO), str(REPO / "tests")]

WIDTH, HEIGHT = 1280, 800


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--study", type=Path, help="an existing study folder (default: make a throw-away one)")
    ap.add_argument("--answer", type=int, default=4, help="clips answered before the shot (default 4)")
    ap.add_argument("-o", "--out", type=Path, default=REPO / "docs" / "images" / "study.png")
    a = ap.parse_args()

    from PIL import Image
    from test_study_setup import fresh_copy, make_study, token_of

    from animgan.core.files import atomic_write_bytes
    from animgan.web.study.app import create_app
    from tests.browser import chrome, serving, wait_for

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if a.study is None:
            from animgan.pipeline.sample_corpus import write_corpus

            write_corpus(work / "sample", seed=0)
            a.study = make_study(work / "sample", work / "made", epochs=3)
        study = fresh_copy(a.study, work / "shown")
        with chrome(work) as d, serving(create_app(study)) as url:
            d.execute_cdp_cmd(
                "Emulation.setDeviceMetricsOverride",
                {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
            )
            d.get(url + "/#token=" + token_of(study, "rater 07"))  # the rater's invite link
            wait_for(d, "document.body.dataset.state === 'start'")
            d.find_element("id", "start-button").click()
            for k in range(a.answer):
                wait_for(
                    d,
                    f"document.body.dataset.state === 'rating' && document.getElementById('rating').dataset.position === '{k}'",
                )
                d.find_element("css selector", f"label[for='similarity-{1 + (2 * k) % 5}']").click()
                d.find_element("css selector", f"label[for='quality-{1 + (3 * k + 2) % 5}']").click()
                d.find_element("id", "save-button").click()
            wait_for(
                d,
                f"document.body.dataset.state === 'rating' && document.getElementById('rating').dataset.position === '{a.answer}'",
            )
            d.find_element("css selector", "label[for='similarity-4']").click()
            from selenium.webdriver.common.action_chains import ActionChains

            ActionChains(d).move_to_element(d.find_element("tag name", "h1")).perform()  # no hover left on a label
            time.sleep(1.5)  # mid-loop: the figures in a pose, not at frame 0
            png = d.get_screenshot_as_png()
    import io

    size = Image.open(io.BytesIO(png)).size
    if size != (WIDTH, HEIGHT):
        raise SystemExit(f"the screenshot is {size}, not {WIDTH}x{HEIGHT}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(a.out, png)
    print(f"{a.out}: {WIDTH}x{HEIGHT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
