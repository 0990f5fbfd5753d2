"""`animgan view`: look at a build (and training runs) in the browser - the clip table, the 3D
player, the retargeting review, lineage, and runs' generated clips and curves - served by
waitress on 127.0.0.1 unless --host says otherwise, answering only requests that name it
(web.server's Host check; --allow-host adds a name)."""

from __future__ import annotations

import argparse

from animgan.commands import UsageError, existing_folder


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", metavar="OUT", help="a build's folder (animgan build -o OUT)")
    p.add_argument(
        "--run", action="append", default=[], metavar="RUN", help="a training run folder to show (repeat for more)"
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0: any free one)")
    p.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="another name the page may be opened by (a proxy's, a DNS name; repeat for more)",
    )
    p.add_argument("--open", action="store_true", help="open the page in the browser")


def run(a: argparse.Namespace) -> int:
    from animgan.web import assets, server
    from animgan.web.viewer.app import create_app
    from animgan.web.viewer.dataset import NotABuild
    from animgan.web.viewer.runs import NotARun

    if not 0 <= a.port <= 65535:
        raise UsageError(f"--port {a.port}: not a port number")
    existing_folder(a.out, "data set folder")
    for run_folder in a.run:
        existing_folder(run_folder, "run folder")
    try:
        app = create_app(a.out, a.run)
    except NotABuild as e:
        raise UsageError(f"{a.out} is not a build the viewer can show: {e}") from None
    except NotARun as e:
        raise UsageError(f"--run {e}") from None
    except assets.MissingAssets as e:
        raise UsageError(str(e)) from None
    exposes = "anyone who can reach it sees the data set"
    try:
        server.serve(app, a.host, a.port, a.open, what="animgan view", allow=a.allow_host, exposes=exposes)
    except ValueError as e:  # a --host or --allow-host that no Host header can name
        raise UsageError(str(e)) from None
    except OSError as e:  # the port is taken, the address is not this machine's
        raise UsageError(f"cannot listen on {a.host}:{a.port}: {e.strerror or e}") from None
    return 0
