"""The 3D player (web/static/player.js on three.js from npm) in a real browser: it draws a
coloured skeleton on the canvas, and the drawing moves between two frames of a moving clip."""

from __future__ import annotations

import json

import numpy as np
from flask import Response

from animgan.core import skeleton as sk
from animgan.web import clips, server
from tests.browser import canvas_pixels, chrome, figure_pixels, serving, wait_for

PAGE = """<!doctype html><html><head><script type="importmap">{{ import_map|safe }}</script></head>
<body><div id="p"></div><script type="module">
import { Player } from "/static/player.js";
const r = await fetch("/clip.json"); const player = new Player(document.getElementById("p"));
player.setClips(await r.json()); window.player = player; window.ready = true;
</script></body></html>"""


def walking_clip(n: int = 20) -> dict:
    rot = np.zeros((n, sk.N_JOINTS, 4))
    rot[..., 0] = 1.0
    root = np.zeros((n, 3))
    root[:, 1] = 1.0
    root[:, 0] = np.linspace(0.0, 1.5, n)  # walks 1.5 m along x
    return clips.payload(rot, root, fps=5.0, title="walk")


def app_with(payloads: list[dict]):
    from flask import render_template_string

    app = server.base_app("player-test")
    app.add_url_rule("/", "page", lambda: render_template_string(PAGE))
    app.add_url_rule("/clip.json", "clip", lambda: Response(json.dumps(payloads), mimetype="application/json"))
    return app


def test_payload_holds_every_joint_and_end_site_per_frame():
    p = walking_clip(7)
    assert p["n_frames"] == 7 and p["n_points"] == sk.N_JOINTS + len(sk.END_SITES)
    assert len(p["positions"]) == 7 * p["n_points"] * 3
    assert p["positions"][1] == 1.0  # the hips at the root height, first frame
    assert all(0 <= j < p["n_points"] and 0 <= q < p["n_points"] for j, q in p["bones"])


def test_player_draws_a_skeleton_that_moves(tmp_path):
    with serving(app_with([walking_clip()])) as url, chrome(tmp_path) as d:
        d.get(url + "/")
        wait_for(d, "window.ready === true")
        d.execute_script("window.player.seek(0)")
        first = canvas_pixels(d)
        d.execute_script("window.player.seek(window.player.duration)")
        last = canvas_pixels(d)
        a, b = figure_pixels(first), figure_pixels(last)
        assert a.sum() > 200 and b.sum() > 200, "no skeleton drawn"
        # the figure walked: its coloured pixels moved (centroid shift in screen x)
        xa, xb = np.nonzero(a)[1].mean(), np.nonzero(b)[1].mean()
        assert abs(xb - xa) > 20, (xa, xb)
        assert d.execute_script("return document.querySelector('.player-frame').textContent").startswith(
            "frame 20 / 20"
        )
        assert "three.js authors" in d.execute_script("return fetch('/vendor/three/LICENSE').then(r => r.text())")


def test_an_installed_package_carries_the_three_files_it_serves():
    """pyproject's package data lists every file of three.js the pages serve (a wheel built after
    `npm ci` then holds them), and nothing of three.js beyond those."""
    from pathlib import Path

    import tomllib

    from animgan.web import assets

    repo = Path(__file__).resolve().parents[1]
    data = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["animgan.web"]
    shipped = {d.removeprefix("node_modules/three/") for d in data if d.startswith("node_modules/")}
    assert shipped == set(assets.THREE_FILES.values())
