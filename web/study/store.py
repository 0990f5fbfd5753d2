"""The study's answers in SQLite (STUDY/answers.sqlite): the raters (their index decides their
order; the SHA-256 of their link's token, web.study.raters) and one row per answer - rater,
reference, method, clip, position, the two scores (column `score`: similarity, the study's only
question at first; `quality`: NULL in an answer given before it was asked), time.

Safe with several raters at once and with a killed server: WAL journal, one connection per call,
every write in a BEGIN IMMEDIATE transaction (writers queue on the busy timeout instead of failing
on a stale snapshot), synchronous=FULL, and a call returns only after its COMMIT, so an answer the
rater was told is stored is on disk.  UNIQUE (rater, clip) and a CHECK on each score hold even
against a caller that skipped the checks here.

An older study's file is brought up to date when the server or `invite` opens it (init: columns
added, nothing rewritten), and read as it is by `report` (Store.answers)."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import astuple, dataclass
from pathlib import Path

SCHEMA = (
    """CREATE TABLE IF NOT EXISTS raters (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    registered TEXT NOT NULL,
    token_hash TEXT
)""",
    """CREATE TABLE IF NOT EXISTS answers (
    id INTEGER PRIMARY KEY,
    rater TEXT NOT NULL REFERENCES raters(name),
    reference TEXT NOT NULL,
    method TEXT NOT NULL,
    clip TEXT NOT NULL,
    position INTEGER NOT NULL,
    score INTEGER NOT NULL CHECK (score BETWEEN 1 AND 5),
    quality INTEGER CHECK (quality BETWEEN 1 AND 5),
    answered_at TEXT NOT NULL,
    UNIQUE (rater, clip),
    UNIQUE (rater, reference, method)
)""",
)
# columns a study's file from before them lacks: (table, column, declaration), added by init
ADDED_COLUMNS = (
    ("raters", "token_hash", "TEXT"),  # links; NULL until the rater is invited
    ("answers", "quality", "INTEGER CHECK (quality BETWEEN 1 AND 5)"),  # the second question; NULL before it
)
# after the column is sure to be there (a study made before links lacks it); NULLs are many
TOKEN_INDEX = "CREATE UNIQUE INDEX IF NOT EXISTS raters_token ON raters (token_hash)"
COLUMNS = "rater, reference, method, clip, position, score, quality, answered_at"


@dataclass(frozen=True)
class Answer:
    rater: str
    reference: str  # the reference's seq_id
    method: str
    clip: str
    position: int
    # the two scores, named by their questions' keys (design.QUESTIONS)
    similarity: int  # column `score`
    quality: int | None  # None: answered before the study asked it (similarity only)
    answered_at: str  # ISO 8601, UTC


def _columns(db: sqlite3.Connection, table: str) -> set[str]:
    return {r[1] for r in db.execute(f"PRAGMA table_info({table})")}


class Refused(Exception):
    """An answer that is not stored, with the HTTP status that says why."""

    status = 409


class Duplicate(Refused):
    pass


class OutOfTurn(Refused):
    pass


class Store:
    def __init__(self, path: str | Path, timeout_s: float = 30.0):
        self.path = Path(path)
        self.timeout_s = timeout_s

    def init(self) -> None:
        """Create the tables (and switch the file to WAL, which it keeps); give a study's file from
        before links its token column (its raters have none until invited), and one from before
        the quality question its quality column (its answers keep NULL there: similarity only)."""
        with self._connect() as db:
            db.execute("PRAGMA journal_mode=WAL")  # not inside a transaction
        with self._write() as db:  # one at a time: the server and `study invite` may start together
            for statement in SCHEMA:
                db.execute(statement)
            for table, column, declaration in ADDED_COLUMNS:
                if column not in _columns(db, table):
                    db.execute(f"ALTER TABLE {table} ADD COLUMN {column} {declaration}")
            db.execute(TOKEN_INDEX)

    @contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        db = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None)
        try:
            db.execute("PRAGMA synchronous=FULL")
            db.execute("PRAGMA foreign_keys=ON")
            yield db
        finally:
            db.close()

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        with self._connect() as db:
            db.execute("BEGIN IMMEDIATE")
            try:
                yield db
            except BaseException:
                db.execute("ROLLBACK")
                raise
            db.execute("COMMIT")

    def invite(self, name: str, token_hash: str, now: str) -> tuple[int, bool]:
        """Give `name` (registered now if new) the link whose token hashes to `token_hash`, in place
        of any earlier one.  -> (the rater's index, 0, 1, ... in order of arrival; whether the name
        was there before)."""
        with self._write() as db:
            new = db.execute("INSERT OR IGNORE INTO raters (name, registered) VALUES (?, ?)", (name, now)).rowcount
            db.execute("UPDATE raters SET token_hash = ? WHERE name = ?", (token_hash, name))
            index = int(db.execute("SELECT id FROM raters WHERE name = ?", (name,)).fetchone()[0]) - 1
        return index, not new

    def rater_by_token(self, token_hash: str) -> tuple[str, int] | None:
        """(name, index) of the rater whose link's token hashes to `token_hash`, if any."""
        # looked up by the hash: a lookup's timing says nothing about the token, whose hash is unknown
        with self._connect() as db:
            row = db.execute("SELECT name, id FROM raters WHERE token_hash = ?", (token_hash,)).fetchone()
        return None if row is None else (str(row[0]), int(row[1]) - 1)

    def rater_index(self, name: str) -> int | None:
        with self._connect() as db:
            row = db.execute("SELECT id FROM raters WHERE name = ?", (name,)).fetchone()
        return None if row is None else int(row[0]) - 1

    def answered(self, name: str) -> set[str]:
        """The clips `name` has answered."""
        with self._connect() as db:
            return {r[0] for r in db.execute("SELECT clip FROM answers WHERE rater = ?", (name,))}

    def add(self, answer: Answer, order: Sequence[str]) -> int:
        """Store `answer` if its clip is the first of the rater's `order` not yet answered
        (else Duplicate / OutOfTurn, nothing stored); committed on return.  -> answers now."""
        if answer.quality is None:  # NULL is for answers from before the question: a new one has both
            raise ValueError("a new answer needs both scores (similarity and quality)")
        with self._write() as db:
            done = {r[0] for r in db.execute("SELECT clip FROM answers WHERE rater = ?", (answer.rater,))}
            if answer.clip in done:
                raise Duplicate("this clip is already answered: an answer cannot be changed")
            expected = next((c for c in order if c not in done), None)
            if answer.clip != expected:
                raise OutOfTurn("this is not the clip to rate now: reload the page")
            try:
                db.execute(f"INSERT INTO answers ({COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?)", astuple(answer))
            except sqlite3.IntegrityError:
                raise Duplicate("this clip is already answered: an answer cannot be changed") from None
            return len(done) + 1

    def answers(self) -> list[Answer]:
        """Every stored answer, in the order stored (quality None where it was not asked)."""
        if not self.path.is_file():
            return []
        with self._connect() as db:
            # read-only: a study's file never served since the quality question came is read as it is
            columns = COLUMNS if "quality" in _columns(db, "answers") else COLUMNS.replace("quality", "NULL")
            return [Answer(*r) for r in db.execute(f"SELECT {columns} FROM answers ORDER BY id")]

    def raters(self) -> list[str]:
        if not self.path.is_file():
            return []
        with self._connect() as db:
            return [r[0] for r in db.execute("SELECT name FROM raters ORDER BY id")]
