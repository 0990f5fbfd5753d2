"""Hostile and careless requests to the rating server (path traversal in clip ids and file names,
unknown ids, oversized and malformed bodies, bad or missing scores for either question, duplicate
and out-of-turn answers, bad rater names) get a 4xx JSON answer and change nothing, even with a rater's valid token; and no
response a rater can get names the method of a clip.  (Requests without a valid token, and other
hosts: tests/test_web_hosts.py.)"""

from __future__ import annotations

import hashlib
import json
import re

import pytest

pytest.importorskip("torch")
pytest.importorskip("flask")

from test_study_setup import N_REFS, answer_all, base_study, fresh_copy, request, rows, token_of  # noqa: E402

from animgan.web.study import design  # noqa: E402
from animgan.web.study.app import create_app  # noqa: E402
from animgan.web.study.raters import invite  # noqa: E402
from animgan.web.study.store import Store  # noqa: E402
from tests.browser import serving  # noqa: E402

LEAKS = re.compile(rb"stc|cgan|c-gan|retriev", re.I)


@pytest.fixture(scope="module")
def study_base(sample_corpus, tmp_path_factory):
    return base_study(sample_corpus, tmp_path_factory)


def snapshot(study_dir):
    files = {
        str(p.relative_to(study_dir)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(study_dir.rglob("*"))
        if p.is_file() and not p.name.startswith("answers.sqlite")
    }
    return (
        rows(study_dir),
        Store(study_dir / "answers.sqlite").raters(),
        files,
        sorted(p.name for p in study_dir.parent.iterdir()),
    )


def test_hostile_requests_are_refused_and_change_nothing(study_base, tmp_path):
    study_dir = fresh_copy(study_base, tmp_path / "study")
    study = design.load(study_dir)
    ann = token_of(study_dir, "ann")
    with serving(create_app(study_dir)) as base:
        done = answer_all(base, ann, limit=2)
        trials = study.trials(0)
        answered, current, later = done[-1]["clip"], trials[2].candidate.clip, trials[5].candidate.clip
        ref_clip = trials[0].reference.clip
        before = snapshot(study_dir)
        good = {"clip": current, "similarity": 3, "quality": 4}
        get_404 = [
            "/api/clips/../study.json",
            "/api/clips/..%2Fstudy.json",
            "/api/clips/%2e%2e%2fstudy.json",
            "/api/clips/..%2F..%2F..%2F..%2Fetc%2Fpasswd",
            "/api/clips/" + "..%2F" * 8 + "etc/passwd",
            f"/api/clips/{current}.json",
            f"/api/clips/{current.upper()}",
            "/api/clips/0123456789abcdef",  # well-formed, not in the study
            "/api/clips/" + "a" * 5000,
            "/study.json",
            "/answers.sqlite",
            f"/clips/{current}.json",
            "/static/../study/study.json",
            "/static/..%2fserver.py",
            "/static/%2e%2e/server.py",
            "/static/..%2F..%2Fpyproject.toml",
            "/vendor/three/../../package.json",
            "/vendor/three/..%2F..%2Fpackage.json",
            "/api/next/../../study.json",
        ]
        for path in get_404:
            status, body, _ = request(base, "GET", path, token=ann)
            assert status == 404, (path, status, body)
        posts = [
            (415, "/api/answers", None, b"clip=x&score=3", {"Content-Type": "application/x-www-form-urlencoded"}),
            (415, "/api/answers", None, b'{"clip": "x", "score": 3}', {"Content-Type": "text/plain"}),
            (400, "/api/answers", None, b"{not json", None),
            (400, "/api/answers", None, b"[" * 60_000, None),  # nested past Python's recursion limit
            (400, "/api/answers", [1, 2, 3], None, None),
            (400, "/api/answers", {"clip": current}, None, None),
            (400, "/api/answers", {"clip": current, "similarity": 3}, None, None),  # the second answer missing
            (400, "/api/answers", {"clip": current, "quality": 4}, None, None),  # the first missing
            (400, "/api/answers", {"clip": current, "score": 3}, None, None),  # the one-question request
            (400, "/api/answers", {**good, "score": 3}, None, None),
            (400, "/api/answers", {**good, "method": "x"}, None, None),
            (400, "/api/answers", {**good, "clip": "../study"}, None, None),
            (400, "/api/answers", {**good, "clip": "../../" + current}, None, None),
            (400, "/api/answers", {**good, "clip": 7}, None, None),
            (404, "/api/answers", {**good, "clip": "0123456789abcdef"}, None, None),
            (404, "/api/answers", {**good, "clip": ref_clip}, None, None),  # a reference is not rated
            (400, "/api/answers", {**good, "rater": "ann"}, None, None),  # the token says who: no name
            (409, "/api/answers", {**good, "clip": answered}, None, None),  # duplicate
            (409, "/api/answers", {**good, "clip": later}, None, None),  # not this clip's turn
            (413, "/api/answers", {**good, "pad": "x" * 70_000}, None, None),
            (404, "/api/raters", {"name": "eve"}, None, None),  # no registering by name: raters are invited
        ]
        for question in ("similarity", "quality"):  # each answer checked on its own, the other one good
            for score in ("5", 5.0, 0, 6, -1, 3.5, True, None, [3], {"v": 3}, float("nan"), 2**63):
                posts.append((400, "/api/answers", {**good, question: score}, None, None))
        posts.append((409, "/api/answers", {"clip": answered, "similarity": 1, "quality": 1}, None, None))
        for want, path, body, raw, headers in posts:
            status, got, _ = request(base, "POST", path, body, raw=raw, headers=headers, token=ann)
            assert status == want, (path, body if raw is None else raw[:40], status, got)
            assert isinstance(got, dict) and got.get("detail"), got  # a reason, in JSON
            if isinstance(body, dict) and set(body) in ({"clip", "similarity"}, {"clip", "quality"}):
                assert "answer both questions" in got["detail"], got
        big = json.dumps({**good, "pad": "x" * 100_000}).encode()
        chunked = request(
            base, "POST", "/api/answers", raw=big, headers={"Transfer-Encoding": "chunked"}, chunked=True, token=ann
        )
        assert chunked[0] == 413, chunked[:2]  # no length said: still refused past 64 KiB
        for method, path, want in [
            ("GET", "/api/next?rater=nobody", 400),
            ("GET", "/api/next?rater=ann", 400),
            ("GET", "/api/answers", 405),
            ("DELETE", "/api/answers", 405),
            ("PUT", "/", 405),
            ("GET", "/api/raters", 404),
        ]:
            assert request(base, method, path, token=ann)[0] == want, (method, path)
        for name in ("", "   ", "x" * 65, "ann\x00", "a\u200fb", 5, None):
            with pytest.raises(ValueError, match="rater's name"):
                invite(study_dir, name)
        assert snapshot(study_dir) == before  # no answer, no rater, no file written or changed
        # and the rater goes on as if nothing happened
        assert request(base, "POST", "/api/answers", good, token=ann)[0] == 200
        assert request(base, "POST", "/api/answers", {**good, "quality": 1}, token=ann)[0] == 409  # final
    assert [r[3] for r in rows(study_dir)] == [t.candidate.clip for t in trials[:3]]
    assert rows(study_dir)[2][5:] == (3, 4)  # both answers, as posted once


def test_no_response_to_a_rater_names_a_method(study_base, tmp_path):
    study_dir = fresh_copy(study_base, tmp_path / "study")
    assert LEAKS.search((study_dir / "study.json").read_bytes())  # the key is on the server: the search works
    seen: list[tuple[str, bytes, bytes]] = []  # (path, body, headers)

    def get(base, method, path, body=None, token=None):
        status, got, headers = request(base, method, path, body, token=token)
        raw = got if isinstance(got, bytes) else json.dumps(got).encode()
        seen.append((path, raw, json.dumps(headers).encode()))
        return status, got

    tokens = {name: token_of(study_dir, name) for name in ("ann", "bob")}
    with serving(create_app(study_dir)) as base:
        for path in ("/", "/static/study.js", "/static/study.css", "/static/player.js"):
            assert get(base, "GET", path)[0] == 200
        for token in tokens.values():
            while True:
                status, nxt = get(base, "GET", "/api/next", token=token)
                t = nxt["trial"]
                if t is None:
                    break
                assert set(t) == {"position", "reference", "clip"}
                for cid in (t["reference"], t["clip"]):
                    assert get(base, "GET", f"/api/clips/{cid}", token=token)[0] == 200
                body = {"clip": t["clip"], "similarity": 2, "quality": 3}
                assert get(base, "POST", "/api/answers", body, token=token)[0] == 200
                assert get(base, "POST", "/api/answers", body, token=token)[0] == 409
            assert get(base, "GET", "/api/next", token=token)[1]["done"] == 3 * N_REFS
        get(base, "GET", "/api/clips/0123456789abcdef", token=tokens["ann"])
        get(
            base,
            "POST",
            "/api/answers",
            {"clip": "0123456789abcdef", "similarity": 2, "quality": 3},
            token=tokens["ann"],
        )
        get(base, "GET", "/api/next")  # and the refusal without a token
    clip_ids = {c for _, b, _ in seen for c in re.findall(rb'"clip": "([0-9a-f]{16})"', b)}
    assert len(clip_ids) == 3 * N_REFS  # every candidate was served
    leaked = [(path, m.group(0)) for path, b, h in seen for m in [LEAKS.search(b + h)] if m]
    assert not leaked, leaked
    titles = {json.loads(b).get("title") for p, b, _ in seen if p.startswith("/api/clips/")}
    assert titles == {"reference", "motion to rate", None}  # None: the unknown id's error
