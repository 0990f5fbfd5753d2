"""Browser tests' tools: Debian's chromium driven headless by selenium (through Debian's
chromedriver; nothing is downloaded), and a Flask app served by waitress on a free local port
in a thread for the length of a test."""

from __future__ import annotations

import base64
import io
import shutil
import threading
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
# Without the background-networking flags chromium keeps dialling out of this closed network.
FLAGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",  # WebGL on the CPU
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
    "--no-first-run",
    "--window-size=1280,900",
]


def need_browser() -> None:
    if not (CHROMIUM and CHROMEDRIVER):
        pytest.skip("chromium and chromium-driver are not installed (apt-get install -y chromium chromium-driver)")


@contextmanager
def chrome(tmp_path: Path):
    """A headless chromium with its own empty profile, quit afterwards."""
    need_browser()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for f in [*FLAGS, f"--user-data-dir={tmp_path / 'chrome-profile'}"]:
        opts.add_argument(f)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


@contextmanager
def serving(app):
    """`app` served by waitress on 127.0.0.1 at a free port: yields the base URL."""
    from waitress import create_server

    # idle keep-alive connections (a browser still open) are dropped within ~2 s, so closing
    # the server does not wait on them
    server = create_server(app, host="127.0.0.1", port=0, threads=8, channel_timeout=2, cleanup_interval=1)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.effective_port}"
    finally:
        server.close()
        thread.join(timeout=10)


def wait_for(driver, script: str, timeout: float = 30.0):
    """Poll a JavaScript expression until it is truthy; its value."""
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout, poll_frequency=0.2).until(lambda d: d.execute_script("return " + script))


def canvas_pixels(driver, selector: str = "canvas") -> np.ndarray:
    """The canvas's drawn pixels (H, W, 3) uint8, read back as a PNG."""
    from PIL import Image

    url = driver.execute_script(f"return document.querySelector({selector!r}).toDataURL('image/png')")
    png = base64.b64decode(url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def figure_pixels(img: np.ndarray, background: tuple[int, int, int] = (247, 247, 245)) -> np.ndarray:
    """Mask of pixels that are strongly coloured (the figures), not the background or grey grid."""
    rgb = img.astype(int)
    spread = rgb.max(axis=2) - rgb.min(axis=2)  # grey grid and background have ~0 spread
    return spread > 60
