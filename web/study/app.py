"""The rating pages of `animgan study serve`: a Flask app on web.server.base_app that shows a rater
the reference and one candidate at a time and stores the answers (store.Store).

The browser only ever sees opaque clip ids: the key (clip -> method) stays in study.json on the
server, no response names a method, and the only files served are the study's clips, by an id
that must be in the study (and animgan's static files).  Routes:

    GET  /                     the page (templates/study.html, static/study.js)
    POST /api/raters           {"name"} -> the rater's progress (a known name resumes)
    GET  /api/next?rater=NAME  the next unanswered trial in the rater's order, or none
    GET  /api/clips/<id>       a clip's player payload
    POST /api/answers          {"rater", "clip", "score"} -> stored (committed) or 4xx, nothing stored
"""

from __future__ import annotations

import unicodedata
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, NoReturn

from flask import Flask, abort, jsonify, render_template, request, send_file
from flask.typing import ResponseReturnValue

from animgan.web import server
from animgan.web.study import design
from animgan.web.study.store import Answer, Refused, Store

MAX_NAME = 64


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _refuse(status: int, detail: str) -> NoReturn:
    abort(status, description=detail)


def _body(keys: set[str]) -> dict[str, Any]:
    """The request's JSON object, which must hold exactly `keys`."""
    if not request.is_json:
        _refuse(415, "send JSON (Content-Type: application/json)")
    try:
        data = request.get_json(silent=True)  # a body over base_app's limit raises 413 here
    except RecursionError:  # "[[[[..." nested past Python's limit
        data = None
    if not isinstance(data, dict) or set(data) != keys:
        _refuse(400, f"the body must be a JSON object with exactly the keys {', '.join(sorted(keys))}")
    return data


def rater_name(value: Any) -> str:
    """A rater's name as given, trimmed: 1 to MAX_NAME printable characters."""
    if not isinstance(value, str):
        _refuse(400, "the rater's name must be a string")
    name = unicodedata.normalize("NFC", value.strip())
    if not 1 <= len(name) <= MAX_NAME or any(unicodedata.category(ch)[0] == "C" for ch in name):
        _refuse(400, f"a rater's name is 1 to {MAX_NAME} printable characters")
    return name


def create_app(folder: str | Path) -> Flask:
    """The rating app for the study in `folder` (refused with StudyError when it is not one)."""
    folder = Path(folder).resolve()
    study = design.load(folder)
    clips = folder / design.CLIPS_DIR
    ids = study.clip_ids()
    store = Store(folder / design.ANSWERS_FILE)
    store.init()
    app = server.base_app(__name__)  # templates from web/study/templates

    def order_of(name: str) -> list[design.Trial]:
        index = store.rater_index(name)
        if index is None:
            _refuse(404, "no rater of that name has started: enter the name on the first page")
        return study.trials(index)

    def progress(name: str, trials: list[design.Trial]) -> dict[str, Any]:
        done = store.answered(name)
        nxt = next((t for t in trials if t.candidate.clip not in done), None)
        trial = (
            None
            if nxt is None
            else {"position": nxt.position, "reference": nxt.reference.clip, "clip": nxt.candidate.clip}
        )
        return {"rater": name, "done": len(done), "total": len(trials), "trial": trial}

    @app.get("/")
    def page() -> ResponseReturnValue:
        return render_template(
            "study.html",
            question=design.QUESTION,
            scale=design.SCALE,
            n_refs=len(study.references),
            n_per_ref=len(study.references[0].candidates) if study.references else 0,
            total=study.n_trials,
        )

    @app.post("/api/raters")
    def register() -> ResponseReturnValue:
        name = rater_name(_body({"name"})["name"])
        index = store.register(name, now())
        return jsonify(progress(name, study.trials(index)))

    @app.get("/api/next")
    def next_trial() -> ResponseReturnValue:
        name = rater_name(request.args.get("rater"))
        return jsonify(progress(name, order_of(name)))

    @app.get("/api/clips/<clip_id>")
    def clip(clip_id: str) -> ResponseReturnValue:
        # the id is checked against the study's own before it is used in a path
        if not design.CLIP_ID.fullmatch(clip_id) or clip_id not in ids:
            _refuse(404, "no such clip")
        return send_file(clips / f"{clip_id}.json", mimetype="application/json")

    @app.post("/api/answers")
    def answer() -> ResponseReturnValue:
        body = _body({"rater", "clip", "score"})
        name = rater_name(body["rater"])
        score, clip_id = body["score"], body["clip"]
        if type(score) is not int or not 1 <= score <= 5:  # not a bool, a float or a string
            _refuse(400, "the score must be a whole number from 1 to 5")
        if not isinstance(clip_id, str) or not design.CLIP_ID.fullmatch(clip_id):
            _refuse(400, "the clip must be a clip id")
        found = study.candidate(clip_id)
        if found is None:
            _refuse(404, "no such clip to rate")
        ref, cand = found
        trials = order_of(name)
        position = next(t.position for t in trials if t.candidate.clip == clip_id)
        row = Answer(name, ref.seq_id, cand.method, clip_id, position, score, now())
        try:
            done = store.add(row, [t.candidate.clip for t in trials])
        except Refused as e:
            _refuse(e.status, str(e))
        return jsonify({"stored": True, "done": done, "total": len(trials)})

    return app
