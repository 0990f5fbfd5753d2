"""The rating pages of `animgan study serve`: a Flask app on web.server.base_app that shows a rater
the reference and one candidate at a time, asks both questions about it (design.QUESTIONS:
similarity to the reference, quality) and stores the two answers as one (store.Store).

The browser only ever sees opaque clip ids: the key (clip -> method) stays in study.json on the
server, no response names a method, and the only files served are the study's clips, by an id
that must be in the study (and animgan's static files).  Raters are invited by the study's owner
(`animgan study invite`, web.study.raters): every request but the page's own files carries the
rater's token in `Authorization: Bearer TOKEN`, and a missing or wrong one gets the same 401.
Routes:

    GET  /                     the page (templates/study.html, static/study.js; it reads the token from the link)
    GET  /api/next             the rater's progress and next unanswered trial in their order, or none
    GET  /api/clips/<id>       a clip's player payload
    POST /api/answers          {"clip", "similarity", "quality"} -> stored (committed) or 4xx, nothing stored
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NoReturn

from flask import Flask, abort, jsonify, render_template, request, send_file
from flask.typing import ResponseReturnValue
from werkzeug.datastructures import WWWAuthenticate
from werkzeug.exceptions import Unauthorized

from animgan.web import server
from animgan.web.study import design, raters
from animgan.web.study.store import Answer, Refused, Store

ANSWER_KEYS = {q.key for q in design.QUESTIONS}
NO_TOKEN = "this needs a rater's link: open the link you were given (its token is missing or no longer valid)"


def _refuse(status: int, detail: str) -> NoReturn:
    abort(status, description=detail)


def _body(keys: set[str]) -> dict[str, Any]:
    """The request's JSON object, which must hold exactly `keys` (a missing answer is named)."""
    # JSON only: a cross-site form or text/plain post (a "simple" request, sent without asking) is refused
    if not request.is_json:
        _refuse(415, "send JSON (Content-Type: application/json)")
    try:
        data = request.get_json(silent=True)  # a body over base_app's limit raises 413 here
    except RecursionError:  # "[[[[..." nested past Python's limit
        data = None
    if isinstance(data, dict) and set(data) < keys and keys - set(data) <= ANSWER_KEYS:
        _refuse(400, f"answer both questions (missing: {', '.join(sorted(keys - set(data)))})")
    if not isinstance(data, dict) or set(data) != keys:
        _refuse(400, f"the body must be a JSON object with exactly the keys {', '.join(sorted(keys))}")
    return data


def _score(body: dict[str, Any], question: design.Question) -> int:
    value = body[question.key]
    if type(value) is not int or value not in question.values:  # not a bool, a float or a string
        _refuse(400, f"the {question.key} answer must be a whole number from 1 to 5")
    return value


def create_app(folder: str | Path) -> Flask:
    """The rating app for the study in `folder` (refused with StudyError when it is not one)."""
    folder = Path(folder).resolve()
    study = design.load(folder)
    clips = folder / design.CLIPS_DIR
    ids = study.clip_ids()
    store = Store(folder / design.ANSWERS_FILE)
    store.init()
    app = server.base_app(__name__)  # templates from web/study/templates

    def rater() -> tuple[str, list[design.Trial]]:
        """The name and order of the rater whose token the request carries; else 401, the same
        for every missing or wrong token, so no answer tells a known name from an unknown one."""
        # a header, never a cookie or the query: a browser attaches it to no cross-site request
        # by itself, and it makes every call a non-simple one (a preflight no other site passes)
        auth = request.authorization
        token = auth.token if auth is not None and auth.type == "bearer" else None
        found = store.rater_by_token(raters.token_hash(token)) if token else None
        if found is None:
            raise Unauthorized(NO_TOKEN, www_authenticate=WWWAuthenticate("bearer"))
        name, index = found
        return name, study.trials(index)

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
            questions=design.QUESTIONS,
            n_refs=len(study.references),
            n_per_ref=len(study.references[0].candidates) if study.references else 0,
            total=study.n_trials,
        )

    @app.get("/api/next")
    def next_trial() -> ResponseReturnValue:
        name, trials = rater()
        if request.args:  # the token says who: a ?rater=NAME (the API before links) is refused, not ignored
            _refuse(400, "/api/next takes no parameters")
        return jsonify(progress(name, trials))

    @app.get("/api/clips/<clip_id>")
    def clip(clip_id: str) -> ResponseReturnValue:
        rater()  # the study's clips are for its raters
        # the id is checked against the study's own before it is used in a path
        if not design.CLIP_ID.fullmatch(clip_id) or clip_id not in ids:
            _refuse(404, "no such clip")
        return send_file(clips / f"{clip_id}.json", mimetype="application/json")

    @app.post("/api/answers")
    def answer() -> ResponseReturnValue:
        name, trials = rater()
        body = _body({"clip"} | ANSWER_KEYS)  # no "rater": the token says who answers
        scores = {q.key: _score(body, q) for q in design.QUESTIONS}  # Answer's fields are named so
        clip_id = body["clip"]
        if not isinstance(clip_id, str) or not design.CLIP_ID.fullmatch(clip_id):
            _refuse(400, "the clip must be a clip id")
        found = study.candidate(clip_id)
        if found is None:
            _refuse(404, "no such clip to rate")
        ref, cand = found
        position = next(t.position for t in trials if t.candidate.clip == clip_id)
        row = Answer(name, ref.seq_id, cand.method, clip_id, position, answered_at=raters.now(), **scores)
        try:
            done = store.add(row, [t.candidate.clip for t in trials])
        except Refused as e:
            _refuse(e.status, str(e))
        return jsonify({"stored": True, "done": done, "total": len(trials)})

    return app
