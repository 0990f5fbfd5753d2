"""The application base both pages share, and serving it: a Flask app that serves animgan's
static files and three.js (a fixed list, nothing else), answers only requests whose Host names
the server itself, refuses bodies over a limit, answers errors as JSON, and runs on waitress
bound to 127.0.0.1 unless told otherwise."""

from __future__ import annotations

import ipaddress
import re
import socket
import sys
import threading
import webbrowser
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

from flask import Flask, Response, abort, jsonify, request, send_file, send_from_directory
from werkzeug.exceptions import HTTPException

from animgan.web import assets

MAX_BODY = 64 * 1024  # the pages post small JSON answers; anything bigger is refused (413)
# an import map resolves the bare "three" specifiers of the player and OrbitControls
IMPORT_MAP = '{"imports": {"three": "/vendor/three/three.module.js", "three/addons/": "/vendor/three/addons/"}}'
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
HOSTS = "ANIMGAN_HOSTS"  # app.config key: the Hosts a request may name
# the characters werkzeug lets through in a Host name (request.host is "" otherwise): no other name can match
HOST_NAME = re.compile(r"[a-z0-9.-]+")


@dataclass(frozen=True)
class Hosts:
    """The names a request's Host header may give, at the server's own port.

    A page of another site that DNS-rebinds its name to this machine reaches the server with its
    own name in Host (the browser sends the name it resolved), so refusing every name but the
    server's own keeps such a page from reading or posting anything."""

    names: frozenset[str]  # lower case, IPv6 without brackets
    any_address: bool = False  # a wildcard bind: any IP literal too (a rebinding page has a name, not one)

    def allows(self, host: str, port: int) -> bool:
        """Whether `host` (werkzeug's request.host: the Host header, ":80" dropped) names this server on `port`."""
        try:
            u = urlsplit("//" + host)
            name, given = u.hostname, u.port or 80  # no port: 80, the only one a browser leaves out
        except ValueError:  # a port that is no number
            return False
        if not name or given != port:
            return False
        return name in self.names or (self.any_address and _is_ip(name))

    def refusal(self, port: int) -> str:
        """The one-line answer to a request naming another host."""
        suffix = "" if port == 80 else f":{port}"
        shown = ", ".join(f"[{n}]{suffix}" if ":" in n else f"{n}{suffix}" for n in sorted(self.names))
        more = " or an IP address" if self.any_address else ""
        return f"421 Misdirected Request: this server answers only as {shown}{more} (more names: --allow-host)\n"


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


def is_loopback(host: str) -> bool:
    """Whether binding `host` keeps the server to this machine."""
    return host == "localhost" or (_is_ip(host) and ipaddress.ip_address(host).is_loopback)


def host_name(value: str) -> str:
    """A host name or IP address as Host gives it (lower case, IPv6 unbracketed); ValueError if
    it is none (a port belongs to --port, not here)."""
    name = value.strip().lower().removeprefix("[").removesuffix("]")
    if _is_ip(name) or HOST_NAME.fullmatch(name):
        return name
    raise ValueError(f"{value!r} is not a host name or IP address (without a port)")


def allowed_hosts(bind: str, extra: Sequence[str] = ()) -> Hosts:
    """The Hosts of a server bound to `bind`: a loopback address answers as 127.0.0.1, localhost
    and [::1]; a wildcard (0.0.0.0, ::) as those, this machine's name and any IP address; any
    other address or name as itself; and every bind as the `extra` names too."""
    names = {host_name(n) for n in extra}
    wildcard = bind in ("", "*") or (_is_ip(bind) and ipaddress.ip_address(bind).is_unspecified)
    if wildcard or is_loopback(bind):
        names.update(LOOPBACK_NAMES)
    if wildcard:
        names.add(socket.gethostname().lower())
    else:
        names.add(host_name(bind))
    return Hosts(frozenset(names), any_address=wildcard)


def base_app(name: str) -> Flask:
    """A Flask app with /static/<file> (animgan's), /vendor/three/<file> (three.js), the Host check
    (loopback names until serve() says the bind) and JSON errors."""
    three = assets.three_dir()  # refuse at start, not at the first page
    app = Flask(name, static_folder=None)
    app.config["MAX_CONTENT_LENGTH"] = MAX_BODY
    app.config[HOSTS] = allowed_hosts("127.0.0.1")
    app.jinja_env.globals["import_map"] = IMPORT_MAP

    @app.before_request
    def own_host_only() -> Any:
        # before routing's verdict too: a foreign Host gets 421 on every path and method, 404s and OPTIONS included
        port = int(request.environ.get("SERVER_PORT") or 0)  # the port the server listens on, not the client's say
        hosts: Hosts = app.config[HOSTS]
        if not hosts.allows(request.host, port):
            return Response(hosts.refusal(port), 421, mimetype="text/plain")
        return None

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
        resp = jsonify(error=e.name, detail=e.description)
        # the exception's own headers (Allow of a 405, WWW-Authenticate of a 401), not its HTML type
        resp.headers.extend((k, v) for k, v in e.get_headers() if k.lower() != "content-type")
        return resp, e.code

    @app.after_request
    def headers(resp: Any) -> Any:
        resp.headers["X-Content-Type-Options"] = "nosniff"
        resp.headers["Cache-Control"] = "no-store"
        return resp

    return app


def warn_if_exposed(host: str, what: str, exposes: str) -> None:
    """Say on stderr that a bind beyond loopback opens the page to the network, and what it shows."""
    if not is_loopback(host):
        print(f"{what}: listening on {host}: {exposes}", file=sys.stderr)


def serve(
    app: Flask,
    host: str = "127.0.0.1",
    port: int = 8000,
    open_browser: bool = False,
    what: str = "",
    allow: Sequence[str] = (),
    exposes: str = "anyone who can reach it sees the page",
) -> None:
    """Serve `app` with waitress until Ctrl-C, answering as `host` (and the `allow` names); print
    the address (and open it when asked), with a warning on stderr for a bind beyond loopback."""
    from waitress import create_server

    app.config[HOSTS] = allowed_hosts(host, allow)
    warn_if_exposed(host, what or app.name, exposes)
    server = create_server(app, host=host, port=port, threads=8)
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{server.effective_port}/"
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
