"""A screenshot of `animgan view` for the README: docs/images/viewer.png, 1280 x 800, a clip
playing beside the clip table, taken in headless chromium with the browser tests' set-up
(tests/browser.py: Debian's chromium and chromedriver, nothing downloaded).

    .venv/bin/python tools/screenshot_viewer.py [OUT] [-o docs/images/viewer.png] [--label walk] [--review]

Without OUT the bundled sample corpus is written and built, with its stages, in a temporary folder.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # tests.browser, when run as a script from anywhere

WIDTH, HEIGHT = 1280, 800


def sample_build(folder: Path) -> Path:
    from animgan.pipeline.build import build
    from animgan.pipeline.sample_corpus import write_corpus
    from animgan.pipeline.stages import StageSettings, run_stages

    write_corpus(folder / "sample", seed=0)
    out = folder / "out"
    build([folder / "sample"], out, progress=False, workers=1)
    run_stages(out, StageSettings(embedding_epochs=5), progress=False, only=["embedding", "augment", "negatives"])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", nargs="?", help="a build (default: the sample corpus, built here)")
    p.add_argument("-o", "--output", default=str(REPO / "docs" / "images" / "viewer.png"))
    p.add_argument("--label", default="walk", help="play the first clip with this label")
    p.add_argument("--review", action="store_true", help="show its retargeting review instead")
    p.add_argument("--seconds", type=float, default=2.0, help="how long it plays before the picture")
    a = p.parse_args(argv)

    from animgan.web.viewer.app import create_app
    from animgan.web.viewer.table import Query
    from tests.browser import chrome, serving, wait_for

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(a.out) if a.out else sample_build(Path(tmp))
        app = create_app(out)
        page = app.extensions.get("animgan_catalogue")
        rows = page.query(Query(filters={"label": (a.label,), "kind": ("real",)}, size=1)).rows if page else []
        hash_ = f"#clip={rows[0]['seq_id']}" if rows else ""
        with serving(app) as url, chrome(Path(tmp)) as d:  # the browser quits first: no open connections
            d.execute_cdp_cmd(
                "Emulation.setDeviceMetricsOverride",
                {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
            )
            d.get(url + "/" + hash_)
            wait_for(
                d, "document.body.dataset.ready === '1' && (document.body.dataset.stage || '').startsWith('clip:')"
            )
            d.execute_script("document.querySelector('#table-body tr.current')?.scrollIntoView({block: 'center'})")
            if a.review:
                d.execute_script("document.getElementById('review-button').click()")
                wait_for(d, "(document.body.dataset.stage || '').startsWith('review')")
            time.sleep(a.seconds)  # playing: the figure mid-stride, not at frame 1
            Path(a.output).parent.mkdir(parents=True, exist_ok=True)
            d.save_screenshot(a.output)
    from PIL import Image

    with Image.open(a.output) as im:
        print(f"wrote {a.output} ({im.size[0]} x {im.size[1]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
