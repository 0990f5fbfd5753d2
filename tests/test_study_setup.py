"""Shared set-up of the study tests (no tests here): one 6-reference study over the project's own
sample corpus with tiny STC-GAN and C-GAN runs, made once per test session and copied for each
test, and a raw HTTP client (http.client sends a path as given: no "../" is tidied away).

The corpus is built with its cross-format copies kept (`keep_duplicates`): deduplicated, its test
split holds 4 clips; with the copies, 15, enough for 6 references.  The other test_study files
import this module as `test_study_setup`, the name pytest gives it, so the cache is one."""

from __future__ import annotations

import http.client
import json
import shutil
import sqlite3
from pathlib import Path
from urllib.parse import urlsplit

from train_settings import TINY

N_REFS = 6
_MADE: dict[str, Path] = {}


# answers.sqlite as studies were made before: without rater links (no token_hash), and before the
# quality question (one score per answer); the migration tests open these
_ANSWERS = """CREATE TABLE answers (
    id INTEGER PRIMARY KEY,
    rater TEXT NOT NULL REFERENCES raters(name),
    reference TEXT NOT NULL,
    method TEXT NOT NULL,
    clip TEXT NOT NULL,
    position INTEGER NOT NULL,
    score INTEGER NOT NULL CHECK (score BETWEEN 1 AND 5),
    answered_at TEXT NOT NULL,
    UNIQUE (rater, clip),
    UNIQUE (rater, reference, method)
);
"""
SCHEMA_BEFORE_LINKS = (
    "CREATE TABLE raters (id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, registered TEXT NOT NULL);\n" + _ANSWERS
)
SCHEMA_BEFORE_QUALITY = (
    "CREATE TABLE raters (id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, registered TEXT NOT NULL, "
    "token_hash TEXT);\n" + _ANSWERS + "CREATE UNIQUE INDEX raters_token ON raters (token_hash);\n"
)


def make_study(corpus: Path, work: Path, n_refs: int = N_REFS, epochs: int = 1) -> Path:
    """Build `corpus` into work/ds, train tiny runs, `animgan study create` work/study."""
    from animgan.cli import main
    from animgan.model.train import train
    from animgan.pipeline.build import build
    from animgan.pipeline.stages import StageSettings, run_stages

    ds = work / "ds"
    build([corpus], ds, progress=False, workers=1, keep_duplicates=True)
    run_stages(ds, StageSettings(embedding_epochs=5), progress=False, only=["embedding", "augment", "negatives"])
    train(ds, work / "stc", "stc", epochs=epochs, seed=0, **TINY)
    train(ds, work / "cgan", "cgan", epochs=epochs, seed=0, **TINY)
    argv = ["study", "create", str(work / "stc"), "--cgan-run", str(work / "cgan"), "--shards", str(ds)]
    assert main([*argv, "-n", str(n_refs), "-o", str(work / "study")]) == 0
    return work / "study"


def base_study(sample_corpus: Path, tmp_path_factory) -> Path:
    """The session's frozen study (made on first use); copy it before answering."""
    if "study" not in _MADE:
        _MADE["study"] = make_study(sample_corpus, tmp_path_factory.mktemp("study_base"))
    return _MADE["study"]


def fresh_copy(study: Path, dest: Path) -> Path:
    shutil.copytree(study, dest, ignore=shutil.ignore_patterns("answers.sqlite*", "report"))
    return dest


def token_of(study: Path, name: str) -> str:
    """The token of a new link for rater `name` (what `animgan study invite` prints after #token=)."""
    from animgan.web.study.raters import invite

    return invite(study, name).link.rpartition("#token=")[2]


def request(
    base: str, method: str, path: str, body=None, raw: bytes | None = None, headers=None, chunked=False, token=None
):
    """(status, parsed JSON or raw bytes, headers) of one request sent exactly as given (the body
    in chunks, with no length, when `chunked`; a rater's `token` as the page sends it)."""
    u = urlsplit(base)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=60)
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    hdrs = {"Content-Type": "application/json"} if data is not None else {}
    if token is not None:
        hdrs["Authorization"] = f"Bearer {token}"
    hdrs.update(headers or {})
    try:
        conn.request(method, path, body=data, headers=hdrs, encode_chunked=chunked)
        r = conn.getresponse()
        content = r.read()
        kind = r.getheader("Content-Type", "")
        return r.status, (json.loads(content) if kind.startswith("application/json") else content), r.getheaders()
    finally:
        conn.close()


def rows(study: Path) -> list[tuple]:
    """Every stored answer straight from SQLite (not through the app's store): rater, reference,
    method, clip, position, similarity (column `score`), quality."""
    db = study / "answers.sqlite"
    if not db.is_file():
        return []
    with sqlite3.connect(db) as c:
        return c.execute(
            "SELECT rater, reference, method, clip, position, score, quality FROM answers ORDER BY rater, position"
        ).fetchall()


def quality_of(k: int) -> int:
    """answer_all's quality answer at position k (another pattern than its similarity's)."""
    return 5 - k % 5


def answer_all(base: str, token: str, score_of=lambda k: 1 + (3 * k) % 5, limit: int | None = None) -> list[dict]:
    """Answer the trials of the rater whose link's token is `token` in order through the API (similarity
    score_of(position), quality quality_of(position)); the trials answered."""
    done = []
    while limit is None or len(done) < limit:
        status, nxt, _ = request(base, "GET", "/api/next", token=token)
        assert status == 200, nxt
        if nxt["trial"] is None:
            break
        t = nxt["trial"]
        body = {"clip": t["clip"], "similarity": score_of(t["position"]), "quality": quality_of(t["position"])}
        status, got, _ = request(base, "POST", "/api/answers", body, token=token)
        assert status == 200, got
        done.append(t)
    return done
