"""`animgan study`: the paper's human rating study (`animgan.web.study`).

animgan study create RUN --cgan-run RUN2 --shards OUT -n 50 -o STUDY [--seed 0]
animgan study serve STUDY [--host 127.0.0.1] [--port 8000]
animgan study report STUDY [-o DIR]
"""

from __future__ import annotations

import argparse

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
    s = sub.add_parser("serve", help="serve the rating pages (answers go to STUDY/answers.sqlite)")
    s.add_argument("study", help="study folder made by `animgan study create`")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    s.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    r = sub.add_parser("report", help="MOS per method with 95%% intervals, paired tests, agreement (Markdown + JSON)")
    r.add_argument("study", help="study folder")
    r.add_argument("-o", "--out", default=None, help="report folder (default STUDY/report)")


def run(a: argparse.Namespace) -> int:
    return {"create": _create, "serve": _serve, "report": _report}[a.action](a)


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
    print(f"{a.out}: {n} references x 3 candidates{short}; serve it with: animgan study serve {a.out}")
    return 0


def _serve(a: argparse.Namespace) -> int:
    from animgan.web.server import serve
    from animgan.web.study.app import create_app
    from animgan.web.study.design import StudyError

    try:
        app = create_app(a.study)
    except StudyError as e:
        raise UsageError(f"study serve: {e}") from None
    serve(app, host=a.host, port=a.port, what="study")
    return 0


def _report(a: argparse.Namespace) -> int:
    from animgan.web.study.report import write_report

    try:
        res = write_report(a.study, a.out)
    except ValueError as e:  # StudyError too
        raise UsageError(f"study report: {e}") from None
    f = lambda x: "n/a" if x is None else f"{x:.2f}"
    for m in res["mos"].values():
        print(f"{m['name']:24s} MOS {f(m['mean'])}  [{f(m['lo'])}, {f(m['hi'])}]  ({m['answers']} answers)")
    print(f"report: {a.out or a.study + '/report'}/report.md")
    return 0
