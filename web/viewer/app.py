"""The viewer's Flask application: the page and its JSON API over one build and its runs.

Requests name clips by seq_id and runs and figures by their number; no request names a file.
Every parameter is checked (unknown ones, bad numbers, unknown ids: 4xx) before anything is read,
and only the build's shards, the inputs its manifest lists (read server-side, never served) and
the figures found in the run folders at start-up are ever opened."""

from __future__ import annotations

import math
import re
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flask import Flask, Response, abort, g, jsonify, render_template, request, send_file

from animgan.schemas import manifest as mf
from animgan.web import server
from animgan.web.viewer import motion, payloads, runs, sources
from animgan.web.viewer.dataset import Build, NotABuild, open_build
from animgan.web.viewer.table import FILTERS, MAX_PAGE, SORTS, Catalogue, Query

SEQ_ID = re.compile(r"[A-Za-z0-9_.:-]{1,128}")
MAX_VALUE = 200  # characters of a filter value or a search
MAX_VALUES = 64  # values of one filter
MAX_TOGETHER = 8  # clips played together
DOWNLOADS = {"glb": "model/gltf-binary", "bvh": "text/plain"}  # file kind -> its media type
QUERY_KEYS = {*FILTERS, "q", "min_s", "max_s", "sort", "order", "page", "size", "has"}


def _number(name: str, lo: float, hi: float, integer: bool = False) -> float | None:
    raw = request.args.get(name)
    if raw is None or raw == "":
        return None
    try:
        v = int(raw) if integer else float(raw)
    except ValueError:
        abort(400, f"{name} must be a number")
    if not (math.isfinite(v) and lo <= v <= hi):
        abort(400, f"{name} must be within {lo:g}..{hi:g}")
    return v


def _text(value: str, name: str) -> str:
    if len(value) > MAX_VALUE:
        abort(400, f"{name} is longer than {MAX_VALUE} characters")
    return value


def parse_query() -> Query:
    """The table query a request's parameters ask for (400 for anything else)."""
    unknown = sorted(set(request.args) - QUERY_KEYS)
    if unknown:
        abort(400, f"unknown parameter {unknown[0]!r}")
    filters = {}
    for col in FILTERS:
        values = request.args.getlist(col)
        if len(values) > MAX_VALUES:
            abort(400, f"more than {MAX_VALUES} values for {col}")
        if values:
            filters[col] = tuple(_text(v, col) for v in values)
    sort = request.args.get("sort", "source_path")
    if sort not in SORTS:
        abort(400, f"cannot sort by {sort[:40]!r}")
    order = request.args.get("order", "asc")
    if order not in ("asc", "desc"):
        abort(400, "order is asc or desc")
    page = _number("page", 0, 10**7, integer=True)
    size = _number("size", 1, MAX_PAGE, integer=True)
    return Query(
        filters=filters,
        search=_text(request.args.get("q", ""), "q"),
        min_s=_number("min_s", 0, 1e7),
        max_s=_number("max_s", 0, 1e7),
        sort=sort,
        descending=order == "desc",
        page=int(page or 0),
        size=int(size or 50),
    )


class LiveBuild:
    """The generation of `out` the viewer serves: the one OUT/CURRENT names, opened again when a
    rebuild publishes a new one (checked per request: one small file read).  A request is served
    from one generation throughout; one that names a clip the new generation lacks gets 404, and
    the files of the one it replaced stay on disk for readers still on it (pipeline.outdir)."""

    def __init__(self, out: str | Path):
        self.out = Path(out)
        self.lock = threading.Lock()
        self.build = open_build(self.out)
        self.cat = Catalogue(self.build)

    def current(self) -> tuple[Build, Catalogue]:
        try:
            newest = mf.generation(self.out)
        except mf.ManifestError:
            newest = self.build.generation  # a damaged pointer: keep serving what we have
        if newest != self.build.generation:
            with self.lock:
                if newest != self.build.generation:
                    try:
                        build = open_build(self.out)
                        self.build, self.cat = build, Catalogue(build)
                    except NotABuild:
                        pass  # the new one cannot be shown: the old one is still complete
        return self.build, self.cat


def create_app(out: str | Path, run_dirs: Sequence[str | Path] = ()) -> Flask:
    """The viewer of the build in `out` (dataset.NotABuild if it is none) and the runs in
    `run_dirs` (runs.NotARun for a folder without a checkpoint)."""
    live = LiveBuild(out)
    run_list = [runs.open_run(r) for r in run_dirs]
    takes = sources.TakeCache()
    generations = runs.Generations()
    app = server.base_app(__name__)  # templates from this package's templates/
    app.json.sort_keys = False  # type: ignore[attr-defined]  # curves and facets keep their order
    name = Path(out).resolve().name
    app.extensions["animgan_live"] = live
    app.extensions["animgan_catalogue"] = live.cat  # for tools and tests: the same queries the API runs (at start)

    @app.before_request
    def pin_generation() -> None:
        g.build, g.cat = live.current()  # one generation for the whole request

    @app.after_request
    def name_generation(resp: Response) -> Response:
        if "build" in g and g.build.generation:
            resp.headers["X-Animgan-Generation"] = g.build.generation  # the page notices a rebuild
        return resp

    def clip_row(seq_id: str) -> dict:
        if not SEQ_ID.fullmatch(seq_id):
            abort(400, "not a clip id")
        row = g.cat.get(seq_id)
        if row is None:
            abort(404, f"no clip {seq_id!r} in this build (if it was rebuilt since the page loaded: reload the page)")
        return row

    def run_of(k: int) -> runs.Run:
        if not 0 <= k < len(run_list):
            abort(404, f"no run {k}")
        return run_list[k]

    @app.get("/")
    def page() -> Any:
        return render_template("viewer.html", name=name)

    @app.get("/api/info")
    def info() -> Any:
        lo, hi = g.cat.durations()
        return jsonify(
            name=name,
            clips=g.cat.total,
            generation=g.build.generation,
            fps=g.build.fps,
            sets=[{"name": s.name, "rows": s.rows, "files": len(s.files)} for s in g.build.sets],
            skipped=list(g.build.skipped),
            facets=g.cat.facets(),
            filters=list(FILTERS),
            sorts=list(SORTS),
            durations=[lo, hi],
            runs=[
                {"index": k, "title": r.title, "model": r.model, "fps": r.fps, "name": r.name}
                for k, r in enumerate(run_list)
            ],
        )

    @app.get("/api/clips")
    def clip_page() -> Any:
        q = parse_query()
        p = g.cat.query(q)
        # has=SEQ_ID (the clips on the page's stage): which of them the filters still keep
        has = request.args.getlist("has")
        if len(has) > MAX_TOGETHER or not all(SEQ_ID.fullmatch(i) for i in has):
            abort(400, f"has=SEQ_ID, at most {MAX_TOGETHER} of them")
        return jsonify(total=p.total, page=p.page, size=p.size, rows=p.rows, has=g.cat.matching(q, has))

    @app.get("/api/facets")
    def facet_counts() -> Any:
        """The filter menus' counts under the other filters, search and duration bounds."""
        return jsonify(g.cat.facets(parse_query()))

    @app.get("/api/clip/<seq_id>")
    def clip_details(seq_id: str) -> Any:
        return jsonify(payloads.details(g.cat, clip_row(seq_id)))

    @app.get("/api/clip/<seq_id>/motion")
    def clip_motion(seq_id: str) -> Any:
        return jsonify(payloads.clip_payload(g.cat, clip_row(seq_id)))

    @app.get("/api/clip/<seq_id>/download.<kind>")
    def clip_download(seq_id: str, kind: str) -> Any:
        """The file `animgan export-gltf` / `export-bvh` writes for this clip, to open in Blender
        or an engine (or three.js's GLTFLoader)."""
        if kind not in DOWNLOADS:
            abort(404, f"no .{kind} download: {', '.join(DOWNLOADS)}")
        row = clip_row(seq_id)
        data = payloads.clip_file(g.cat, row, kind)
        return Response(
            data, mimetype=DOWNLOADS[kind], headers={"Content-Disposition": f'attachment; filename="{seq_id}.{kind}"'}
        )

    @app.get("/api/motion")
    def together() -> Any:
        ids = request.args.getlist("id")
        if set(request.args) - {"id"} or not 1 <= len(ids) <= MAX_TOGETHER:
            abort(400, f"id=SEQ_ID, 1 to {MAX_TOGETHER} of them")
        return jsonify([payloads.clip_payload(g.cat, clip_row(i)) for i in ids])

    @app.get("/api/clip/<seq_id>/review")
    def clip_review(seq_id: str) -> Any:
        row = clip_row(seq_id)
        try:
            return jsonify(payloads.review_payload(g.build, g.cat, takes, row))
        except sources.SourceUnavailable as e:
            return jsonify(error="no review", kind=e.kind, detail=e.reason), 409

    @app.get("/api/runs/<int:k>")
    def run_info(k: int) -> Any:
        r = run_of(k)
        return jsonify(
            index=k,
            title=r.title,
            model=r.model,
            fps=r.fps,
            summary={key: v for key, v in r.summary.items() if not isinstance(v, (dict, list))},
            figures=[{"index": i, "title": f.title} for i, f in enumerate(r.figures)],
            verdicts=list(r.verdicts),
            curves=runs.curves(r),
        )

    @app.get("/api/runs/<int:k>/figures/<int:f>")
    def run_figure(k: int, f: int) -> Any:
        r = run_of(k)
        if not 0 <= f < len(r.figures):
            abort(404, f"no figure {f}")
        path = r.figures[f].path
        if not (path.is_file() and path.resolve().is_relative_to(r.path.resolve())):
            abort(404, f"figure {f} is gone")  # replaced by a link out of the run since start-up
        return send_file(path, mimetype="image/png")

    @app.post("/api/runs/<int:k>/generate")
    def run_generate(k: int) -> Any:
        r = run_of(k)
        body = request.get_json(silent=True)
        if not isinstance(body, dict) or set(body) - {"reference", "n", "seed"}:
            abort(400, 'a JSON object {"reference": SEQ_ID, "n": 1..6, "seed": 0..}')
        ref_id, n, seed = body.get("reference"), body.get("n", 3), body.get("seed", 0)
        if not isinstance(ref_id, str):
            abort(400, "reference must be a clip id")
        if not (isinstance(n, int) and 1 <= n <= runs.MAX_SAMPLES) or not (isinstance(seed, int) and 0 <= seed < 2**31):
            abort(400, f"n is 1..{runs.MAX_SAMPLES} and seed 0..2^31-1")
        row = clip_row(ref_id)
        where = g.cat.location(row["seq_id"])
        assert where is not None
        ref = motion.clip(*where)
        try:
            samples = generations.generate(r, ref, n, seed)
        except runs.GenerationRefused as e:
            abort(409, str(e))
        ref_payload = payloads.clip_payload(g.cat, row)
        model = runs.MODEL_NAMES.get(r.model, r.model)
        return jsonify(clips=payloads.generated_payload(row, ref_payload, samples, model, seed), run=r.title)

    return app
