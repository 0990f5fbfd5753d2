"""Raters' links: the study's owner invites each rater by name (`animgan study invite`) and hands
out the link printed, which carries an unguessable token; a request names its rater by that token
alone, so a name is a label, never a credential.

The database keeps only the token's SHA-256 (store.Store.invite): a copy of answers.sqlite lets no
one rate.  A new link for a name replaces its earlier one (a lost link is renewed so; the rater
keeps their order and answers), and the raters of a study made before links get theirs so."""

from __future__ import annotations

import hashlib
import secrets
import unicodedata
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

from animgan.web.study import design
from animgan.web.study.store import Store

MAX_NAME = 64
TOKEN_BYTES = 32  # 256 random bits: not guessed, not enumerated
DEFAULT_URL = "http://127.0.0.1:8000/"


@dataclass(frozen=True)
class Invitation:
    name: str
    link: str  # the page's address with #token=...
    existed: bool  # the name was a rater already: they go on where they stopped, any earlier link is dead


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def check_name(value: Any) -> str:
    """A rater's name as given, trimmed: 1 to MAX_NAME printable characters (ValueError else)."""
    if not isinstance(value, str):
        raise ValueError("a rater's name must be a string")
    name = unicodedata.normalize("NFC", value.strip())
    if not 1 <= len(name) <= MAX_NAME or any(unicodedata.category(ch)[0] == "C" for ch in name):
        raise ValueError(f"a rater's name is 1 to {MAX_NAME} printable characters")
    return name


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8", "surrogatepass")).hexdigest()


def link(base_url: str, token: str) -> str:
    """`base_url` with the token in its fragment (ValueError for a URL that is not http(s)://HOST).

    In the fragment, not the query: a browser never sends a fragment, so the token stays out of
    request lines, server and proxy logs and Referer headers; the page reads it from there."""
    u = urlsplit(base_url)
    if u.scheme not in ("http", "https") or not u.hostname:
        raise ValueError(f"{base_url!r} is not an http:// or https:// address")
    return urlunsplit((u.scheme, u.netloc, u.path or "/", u.query, f"token={token}"))


def invite(folder: str | Path, name: str, base_url: str = DEFAULT_URL) -> Invitation:
    """A new link for rater `name` of the study in `folder` (StudyError if it is none; ValueError
    for a bad name or URL), stored before it is returned."""
    folder = Path(folder)
    design.load(folder)  # a study, not any folder: answers.sqlite is made only beside a study.json
    name = check_name(name)
    token = secrets.token_urlsafe(TOKEN_BYTES)
    shown = link(base_url, token)  # a bad URL is refused before anything is written
    store = Store(folder / design.ANSWERS_FILE)
    store.init()
    _, existed = store.invite(name, token_hash(token), now())
    return Invitation(name, shown, existed)
