"""The application base both pages share, and serving it: a Flask app that serves animgan's
static files and three.js (a fixed list, nothing else), refuses bodies over a limit, answers
errors as JSON, and runs on waitress bound to 127.0.0.1 unless told otherwise."""

from __future__ import annotations

import sys
import threading
import webbrowser
from typing import Any

from flask import Flask, abort, jsonify, send_file, send_from_directory
from werkzeug.exceptions import HTTPException

from animgan.web import assets

MAX_BODY = 64 * 1024  # the pages post small JSON answers; anything bigger is refused (413)
# an import map resolves the bare "three" specifiers of the player and OrbitControls
IMPORT_MAP = '{"imports": {"three": "/vendor/three/three.module.js", "three/addons/": "/vendor/three/addons/"}}'


def base_app(name: str) -> Flask:
    """A Flask app with /static/<file> (animgan's), /vendor/three/<file> (three.js) and JSON errors."""
    three = assets.three_dir()  # refuse at start, not at the first page
    app = Flask(name, static_folder=None)
    app.config["MAX_CONTENT_LENGTH"] = MAX_BODY
    app.jinja_env.globals["import_map"] = IMPORT_MAP

    @app.get("/static/<path:name>")
    def static_file(name: str) -> Any:
        return send_from_directory(assets.STATIC, name)  # safe_join: no way out of static/

    @app.get("/vendor/three/<path:name>")
    def three_file(name: str) -> Any:
        rel = assets.THREE_FILES.get(name)
        if rel is None:
            abort(404)
        mime = "text/plain" if name == "LICENSE" else "text/javascript"
        return send_file(three / rel, mimetype=mime)

    @app.errorhandler(HTTPException)
    def http_error(e: HTTPException) -> Any:
        return jsonify(error=e.name, detail=e.description), e.code

    @app.after_request
    def headers(resp: Any) -> Any:
        resp.headers["X-Content-Type-Options"] = "nosniff"
        resp.headers["Cache-Control"] = "no-store"
        return resp

    return app


def serve(app: Flask, host: str = "127.0.0.1", port: int = 8000, open_browser: bool = False, what: str = "") -> None:
    """Serve `app` with waitress until Ctrl-C; print the address (and open it when asked)."""
    from waitress import create_server

    server = create_server(app, host=host, port=port, threads=8)
    url = f"http://{host}:{server.effective_port}/"
    print(f"{what or app.name}: {url}  (Ctrl-C stops)", flush=True)
    if open_browser:
        threading.Timer(0.5, webbrowser.open, (url,)).start()
    try:
        server.run()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        print("stopped", file=sys.stderr)
