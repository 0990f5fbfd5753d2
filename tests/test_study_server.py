"""The rating server under load, under a kill and on an older study: two raters answering both
questions at once through the real server lose nothing and one answer posted eight times at once is
stored once; `animgan study serve` killed with SIGKILL while a rater answers keeps every answer it
acknowledged, and a restarted server goes on with the rater's next clip; a study whose answers.sqlite
predates the quality question opens, keeps its similarity-only answers and goes on with both."""

from __future__ import annotations

import re
import sqlite3
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("flask")

from test_study_setup import (  # noqa: E402
    N_REFS,
    SCHEMA_BEFORE_QUALITY,
    answer_all,
    base_study,
    fresh_copy,
    quality_of,
    request,
    rows,
    token_of,
)

from animgan.web.study import design  # noqa: E402
from animgan.web.study.app import create_app  # noqa: E402
from animgan.web.study.store import Store  # noqa: E402
from tests.browser import serving  # noqa: E402

TOTAL = 3 * N_REFS


@pytest.fixture(scope="module")
def study_base(sample_corpus, tmp_path_factory):
    return base_study(sample_corpus, tmp_path_factory)


def test_two_raters_answering_at_once_lose_nothing(study_base, tmp_path):
    study_dir = fresh_copy(study_base, tmp_path / "study")
    statuses: list[tuple[str, int, int]] = []
    together = threading.Barrier(2, timeout=60)
    failures = []

    tokens = {name: token_of(study_dir, name) for name in ("bob", "ann", "cy")}  # indexes 0, 1, 2

    def rater(name: str, base: str) -> None:
        try:
            for k in range(TOTAL):
                status, nxt, _ = request(base, "GET", "/api/next", token=tokens[name])
                t = nxt["trial"]
                together.wait()  # both answers in flight at the same moment
                body = {"clip": t["clip"], "similarity": 1 + (k + len(name)) % 5, "quality": 1 + (2 * k) % 5}
                status, got, _ = request(base, "POST", "/api/answers", body, token=tokens[name])
                statuses.append((name, k, status))
        except BaseException as e:  # the assertion below names it
            failures.append(repr(e))
            together.abort()

    with serving(create_app(study_dir)) as base:
        threads = [threading.Thread(target=rater, args=(n, base)) for n in ("ann", "bob")]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
        assert not failures, failures
        assert Counter(s for _, _, s in statuses) == {200: 2 * TOTAL}

        # one answer sent by eight clients at once: stored once, the seven others refused
        clip = request(base, "GET", "/api/next", token=tokens["cy"])[1]["trial"]["clip"]
        eight = threading.Barrier(8, timeout=60)
        got: list[int] = []

        def post() -> None:
            eight.wait()
            body = {"clip": clip, "similarity": 3, "quality": 4}
            got.append(request(base, "POST", "/api/answers", body, token=tokens["cy"])[0])

        posters = [threading.Thread(target=post) for _ in range(8)]
        for t in posters:
            t.start()
        for t in posters:
            t.join(timeout=60)
        assert sorted(got) == [200] + [409] * 7

    stored = rows(study_dir)
    study = design.load(study_dir)
    for name in ("ann", "bob"):
        i = Store(study_dir / "answers.sqlite").rater_index(name)  # by invitation
        mine = [r for r in stored if r[0] == name]
        assert [r[4] for r in mine] == list(range(TOTAL))  # every position, once
        assert [r[5] for r in mine] == [1 + (k + len(name)) % 5 for k in range(TOTAL)]  # similarity
        assert [r[6] for r in mine] == [1 + (2 * k) % 5 for k in range(TOTAL)]  # quality, beside it
        assert [r[3] for r in mine] == [t.candidate.clip for t in study.trials(i)]  # each in its own order
    assert [r[3:] for r in stored if r[0] == "cy"] == [(clip, 0, 3, 4)]
    assert len(stored) == 2 * TOTAL + 1
    assert sorted(Store(study_dir / "answers.sqlite").rater_index(n) for n in ("ann", "bob", "cy")) == [0, 1, 2]


def _serve(study: Path) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "animgan", "study", "serve", str(study), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    found: list[str] = []

    def read() -> None:  # the first line names the address; the rest is drained so the pipe never fills
        assert proc.stdout is not None
        for line in proc.stdout:
            m = re.search(r"http://127\.0\.0\.1:\d+", line)
            if m and not found:
                found.append(m.group(0))

    threading.Thread(target=read, daemon=True).start()
    for _ in range(300):
        if found or proc.poll() is not None:
            break
        threading.Event().wait(0.1)
    if not found:
        proc.kill()
        pytest.fail(f"animgan study serve did not start (exit {proc.poll()})")
    return proc, found[0]


def test_a_killed_server_keeps_every_stored_answer(study_base, tmp_path):
    study_dir = fresh_copy(study_base, tmp_path / "study")
    trials = None
    ann = token_of(study_dir, "ann")
    proc, base = _serve(study_dir)
    try:
        answer_all(base, ann, limit=3)
        acked: list[str] = []
        stop = threading.Event()

        def keep_answering() -> None:
            try:
                while not stop.is_set():
                    t = request(base, "GET", "/api/next", token=ann)[1]["trial"]
                    if t is None:
                        return
                    body = {"clip": t["clip"], "similarity": 4, "quality": 2}
                    if request(base, "POST", "/api/answers", body, token=ann)[0] == 200:
                        acked.append(t["clip"])
            except OSError:  # the server is gone
                return

        poster = threading.Thread(target=keep_answering)
        poster.start()
        while len(acked) < 4 and poster.is_alive():
            threading.Event().wait(0.005)
        proc.kill()  # SIGKILL while answers are still arriving
        proc.wait(timeout=30)
        stop.set()
        poster.join(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stored = [r[3] for r in rows(study_dir) if r[0] == "ann"]
    assert set(acked) <= set(stored)  # every answer the rater was told is saved, is
    assert 3 + len(acked) <= len(stored) <= 3 + len(acked) + 1  # at most one committed but not yet told
    with sqlite3.connect(study_dir / "answers.sqlite") as db:
        assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)

    trials = design.load(study_dir).trials(0)
    assert stored == [t.candidate.clip for t in trials[: len(stored)]]
    proc, base = _serve(study_dir)
    try:
        nxt = request(base, "GET", "/api/next", token=ann)[1]
        assert nxt["done"] == len(stored) and nxt["trial"]["clip"] == trials[len(stored)].candidate.clip
        body = {"clip": stored[-1], "similarity": 1, "quality": 1}
        status, again, _ = request(base, "POST", "/api/answers", body, token=ann)
        assert status == 409  # an answer stored before the kill still counts as given
        rest = answer_all(base, ann)
        assert len(stored) + len(rest) == TOTAL
    finally:
        proc.kill()
        proc.wait()
    assert [r[3] for r in rows(study_dir) if r[0] == "ann"] == [t.candidate.clip for t in trials]


def similarity_only_study(study_dir: Path, answered: int) -> str:
    """Make study_dir's answers.sqlite as a server before the quality question left it: rater ann
    invited, her first `answered` trials rated 1-5 for similarity alone.  -> ann's token."""
    from animgan.web.study.raters import token_hash

    trials = design.load(study_dir).trials(0)
    token = "ann-s-link-from-before"
    with sqlite3.connect(study_dir / design.ANSWERS_FILE) as db:
        db.executescript(SCHEMA_BEFORE_QUALITY)
        db.execute("INSERT INTO raters (name, registered, token_hash) VALUES ('ann', 't', ?)", (token_hash(token),))
        for t in trials[:answered]:
            row = ("ann", t.reference.seq_id, t.candidate.method, t.candidate.clip, t.position, 1 + t.position % 5)
            db.execute(
                "INSERT INTO answers (rater, reference, method, clip, position, score, answered_at) "
                "VALUES (?, ?, ?, ?, ?, ?, 't')",
                row,
            )
    return token


def test_an_older_study_opens_and_goes_on_with_both_questions(study_base, tmp_path):
    study_dir = fresh_copy(study_base, tmp_path / "study")
    ann = similarity_only_study(study_dir, answered=4)
    trials = design.load(study_dir).trials(0)
    with serving(create_app(study_dir)) as base:  # opens it, adding the quality column
        nxt = request(base, "GET", "/api/next", token=ann)[1]
        assert nxt["rater"] == "ann" and nxt["done"] == 4 and nxt["trial"]["clip"] == trials[4].candidate.clip
        one = {"clip": trials[4].candidate.clip, "similarity": 2}  # the old request: one score
        assert request(base, "POST", "/api/answers", one, token=ann)[0] == 400
        old_key = {"clip": trials[4].candidate.clip, "score": 2}
        assert request(base, "POST", "/api/answers", old_key, token=ann)[0] == 400
        rest = answer_all(base, ann)
        assert len(rest) == TOTAL - 4
    stored = rows(study_dir)
    assert [r[3] for r in stored] == [t.candidate.clip for t in trials]
    assert [r[5:] for r in stored[:4]] == [(1 + k % 5, None) for k in range(4)]  # kept, similarity only
    assert [r[6] for r in stored[4:]] == [quality_of(k) for k in range(4, TOTAL)]
    with sqlite3.connect(study_dir / design.ANSWERS_FILE) as db:
        assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        with pytest.raises(sqlite3.IntegrityError):  # the added column's CHECK holds too
            db.execute("UPDATE answers SET quality = 6 WHERE position = 5")
    got = Store(study_dir / design.ANSWERS_FILE).answers()
    assert [(a.similarity, a.quality) for a in got] == [r[5:] for r in stored]
