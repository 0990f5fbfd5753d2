"""`animgan study`: the paper's human rating study (`animgan.web.study`).

animgan study create RUN --cgan-run RUN2 --shards OUT -n 50 -o STUDY [--seed 0]
animgan study invite STUDY --rater NAME [--rater NAME2 ...] [--url http://127.0.0.1:8000/]
animgan study serve STUDY [--host 127.0.0.1] [--port 8000] [--allow-host NAME ...]
animgan study report STUDY [-o DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from animgan.commands import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    c = sub.add_parser(
        "create",
        help="generate and freeze the study's clips (references of the test split, three candidates each)",
        description="Choose n references from the test split of --shards and freeze, for each, a retrieved "
        "real clip with its label, the C-GAN clip for the label and the STC-GAN clip for the reference.",
    )
    c.add_argument("run", help="STC-GAN run folder")
    c.add_argument("--cgan-run", required=True, help="C-GAN run folder (its label field names the labels)")
    c.add_argument("--shards", required=True, help="built data set folder the runs were trained on")
    c.add_argument("-n", "--n-refs", type=int, default=50, help="references (default 50, as in the paper)")
    c.add_argument("-o", "--out", required=True, help="the study folder to make (must not exist)")
    c.add_argument("--seed", type=int, default=0, help="references, retrieval, noise and every rater's order")
    c.add_argument("--no-foot-cleanup", action="store_true", help="show the generators' raw feet")
    i = sub.add_parser(
        "invite",
        help="print each rater's own link to the rating pages (a new link for a name replaces its earlier one)",
        description="Make a link with an unguessable token for each rater: only a rater's link can rate, "
        "as that rater. A name is a label (a participant code does); inviting a name again gives it a new "
        "link and the rater goes on where they stopped.",
    )
    i.add_argument("study", help="study folder made by `animgan study create`")
    i.add_argument("--rater", action="append", required=True, metavar="NAME", help="the rater's name (repeat for more)")
    i.add_argument(
        "--url",
        default="http://127.0.0.1:8000/",
        help="the address raters open, as `study serve` answers it (default http://127.0.0.1:8000/)",
    )
    s = sub.add_parser("serve", help="serve the rating pages to invited raters (answers go to STUDY/answers.sqlite)")
    s.add_argument("study", help="study folder made by `animgan study create`")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    s.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    s.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="another name raters may open the page by (a proxy's, a DNS name; repeat for more)",
    )
    r = sub.add_parser(
        "report",
        help="MOS per question (similarity, quality) and method with 95%% intervals, paired tests, agreement "
        "(Markdown + JSON)",
    )
    r.add_argument("study", help="study folder")
    r.add_argument("-o", "--out", default=None, help="report folder (default STUDY/report)")


def run(a: argparse.Namespace) -> int:
    return {"create": _create, "invite": _invite, "serve": _serve, "report": _report}[a.action](a)


def _create(a: argparse.Namespace) -> int:
    from animgan.web.study.create import create_study

    try:
        study = create_study(
            a.run, a.cgan_run, a.shards, a.out, n_refs=a.n_refs, seed=a.seed, foot_cleanup=not a.no_foot_cleanup
        )
    except (ValueError, FileExistsError, FileNotFoundError) as e:
        raise UsageError(f"study create: {e}") from None
    n = len(study.references)
    short = f" (the test split has {n} usable clips)" if n < a.n_refs else ""
    print(
        f"{a.out}: {n} references x 3 candidates{short}; invite raters with: animgan study invite {a.out} --rater NAME"
    )
    return 0


def _invite(a: argparse.Namespace) -> int:
    from animgan.web.study.raters import invite

    for name in a.rater:
        try:
            inv = invite(a.study, name, a.url)
        except ValueError as e:  # StudyError too
            raise UsageError(f"study invite: {e}") from None
        again = (
            "  (a rater already: goes on where they stopped; an earlier link no longer works)" if inv.existed else ""
        )
        print(f"{inv.name}: {inv.link}{again}")
    return 0


def _serve(a: argparse.Namespace) -> int:
    from animgan.web.server import serve
    from animgan.web.study import design
    from animgan.web.study.app import create_app
    from animgan.web.study.store import Store

    if not 0 <= a.port <= 65535:
        raise UsageError(f"--port {a.port}: not a port number")
    try:
        app = create_app(a.study)
    except design.StudyError as e:
        raise UsageError(f"study serve: {e}") from None
    n = len(Store(Path(a.study) / design.ANSWERS_FILE).raters())
    print(f"study: {n} rater(s) so far; each needs a link: animgan study invite {a.study} --rater NAME", flush=True)
    exposes = "anyone who can reach it sees the page (only an invited rater's link rates)"
    try:
        serve(app, host=a.host, port=a.port, what="study", allow=a.allow_host, exposes=exposes)
    except ValueError as e:  # a --host or --allow-host that no Host header can name
        raise UsageError(f"study serve: {e}") from None
    except OSError as e:  # the port is taken, the address is not this machine's
        raise UsageError(f"study serve: cannot listen on {a.host}:{a.port}: {e.strerror or e}") from None
    return 0


def _report(a: argparse.Namespace) -> int:
    from animgan.web.study.report import write_report

    try:
        res = write_report(a.study, a.out)
    except ValueError as e:  # StudyError too
        raise UsageError(f"study report: {e}") from None
    f = lambda x: "n/a" if x is None else f"{x:.2f}"
    for q in res["questions"].values():
        print(f"{q['name']}:")
        for m in q["mos"].values():
            print(f"  {m['name']:24s} MOS {f(m['mean'])}  [{f(m['lo'])}, {f(m['hi'])}]  ({m['answers']} answers)")
    print(f"report: {a.out or a.study + '/report'}/report.md")
    return 0
