"""The study's design: the frozen record in STUDY/study.json (references, their candidates under
opaque clip ids, the key from clip id to method that only the server reads) as typed records,
each rater's counterbalanced order of trials, and the two questions every candidate is rated on
(the paper's: similarity to the reference and quality, each 1-5).

Order: a rater's references come in a random order drawn from (study seed, rater index); within
each reference its three candidates follow one row of a Williams design for three treatments
(the cyclic Latin square and its mirror: all six orders), block k of rater r taking row
(r + k) mod 6.  Every six blocks each candidate therefore sits in each position twice and follows
each other candidate equally often, and consecutive raters start on different rows.  Nothing of
the order is stored: it is recomputed from the seed and the rater's index, so a resumed rater
gets the same one."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

METHODS = ("retrieval", "cgan", "stc")  # the paper's three candidates, named as in model.evaluate
METHOD_NAMES = {"retrieval": "Retrieval (real clip)", "cgan": "C-GAN", "stc": "STC-GAN"}
QUESTION = "How similar in meaning is this motion to the reference?"
SCALE = (
    (1, "Not similar at all"),
    (2, "Slightly similar"),
    (3, "Somewhat similar"),
    (4, "Very similar"),
    (5, "Same meaning"),
)
# the paper's second question, "the quality (realism)" of each candidate, asked of the motion alone
QUALITY_QUESTION = "How natural and realistic does this motion look?"
QUALITY_SCALE = (
    (1, "Not natural at all"),
    (2, "Slightly natural"),
    (3, "Somewhat natural"),
    (4, "Very natural"),
    (5, "Like a real person"),
)
STUDY_FILE = "study.json"
CLIPS_DIR = "clips"
ANSWERS_FILE = "answers.sqlite"
FORMAT, VERSION = "animgan-study", 1
CLIP_ID = re.compile(r"[0-9a-f]{16}")  # secrets.token_hex(8): says nothing about the clip


@dataclass(frozen=True)
class Question:
    key: str  # the answer's key in the API, in store.Answer and in the report (its column: store.COLUMNS)
    name: str  # short, for tables and charts
    text: str
    scale: tuple[tuple[int, str], ...]  # (value, what it means)

    @property
    def values(self) -> list[int]:
        return [v for v, _ in self.scale]


# every candidate gets both, in this order; similarity first: it was the study's only question,
# and a study's answers from then are similarity answers
QUESTIONS = (
    Question("similarity", "Similarity to the reference", QUESTION, SCALE),
    Question("quality", "Quality (natural, realistic)", QUALITY_QUESTION, QUALITY_SCALE),
)


class StudyError(ValueError):
    """A study folder that is missing, damaged or of another format."""


@dataclass(frozen=True)
class Candidate:
    clip: str  # opaque id: the file clips/<id>.json
    method: str  # one of METHODS
    source: str | None = None  # retrieval: the retrieved clip's seq_id
    seed: int | None = None  # generated: the noise seed


@dataclass(frozen=True)
class Reference:
    seq_id: str
    label: str
    clip: str
    candidates: tuple[Candidate, ...]  # in METHODS order


@dataclass(frozen=True)
class Trial:
    position: int  # 0-based place in the rater's order
    reference: Reference
    candidate: Candidate


@dataclass(frozen=True)
class Study:
    seed: int
    references: tuple[Reference, ...]
    settings: dict = field(default_factory=dict)
    created: str = ""

    @property
    def n_trials(self) -> int:
        return sum(len(r.candidates) for r in self.references)

    def clip_ids(self) -> frozenset[str]:
        return frozenset([r.clip for r in self.references] + [c.clip for r in self.references for c in r.candidates])

    def candidate(self, clip: str) -> tuple[Reference, Candidate] | None:
        for r in self.references:
            for c in r.candidates:
                if c.clip == clip:
                    return r, c
        return None

    def trials(self, rater_index: int) -> list[Trial]:
        n_cands = len(self.references[0].candidates) if self.references else 0
        return [
            Trial(k, self.references[f], self.references[f].candidates[s])
            for k, (f, s) in enumerate(rater_order(len(self.references), n_cands, self.seed, rater_index))
        ]


def williams(t: int) -> list[tuple[int, ...]]:
    """Rows of a Williams design for t treatments: each treatment once in each position per t
    rows (2t for odd t, the square and its mirror), and each ordered pair adjacent equally often."""
    first = [0]
    lo, hi = 1, t - 1
    while len(first) < t:
        first.append(lo)
        lo += 1
        if len(first) < t:
            first.append(hi)
            hi -= 1
    rows = [tuple((x + i) % t for x in first) for i in range(t)]
    return rows + [r[::-1] for r in rows] if t % 2 else rows


def rater_order(n_refs: int, n_cands: int, seed: int, rater_index: int) -> list[tuple[int, int]]:
    """(reference index, candidate slot) for every trial of one rater, in the order shown."""
    if n_cands == 0:
        return []
    refs = np.random.default_rng([seed, rater_index]).permutation(n_refs)
    rows = williams(n_cands)
    return [(int(f), s) for k, f in enumerate(refs) for s in rows[(rater_index + k) % len(rows)]]


def to_json(study: Study) -> dict:
    """study.json's content: the references by clip id and, apart, the key (clip id -> method)."""
    key: dict[str, dict] = {}
    refs = []
    for r in study.references:
        key[r.clip] = {"role": "reference", "reference": r.seq_id}
        for c in r.candidates:
            key[c.clip] = {"role": "candidate", "reference": r.seq_id, "method": c.method}
            key[c.clip] |= {"source": c.source} if c.source is not None else {}
            key[c.clip] |= {"seed": c.seed} if c.seed is not None else {}
        refs.append(
            {"seq_id": r.seq_id, "label": r.label, "clip": r.clip, "candidates": [c.clip for c in r.candidates]}
        )
    return {
        "format": FORMAT,
        "version": VERSION,
        "created": study.created,
        "seed": study.seed,
        "methods": list(METHODS),
        "design": "references shuffled per rater (seed, rater index); candidates by Williams rows (rater + block) mod 6",
        "settings": study.settings,
        "references": refs,
        "key": key,
    }


def load(folder: str | Path) -> Study:
    """The study in `folder`, checked: every clip id well-formed, in the key and on disk."""
    folder = Path(folder)
    path = folder / STUDY_FILE
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise StudyError(
            f"{folder}: not a study folder (no {STUDY_FILE}; make one with `animgan study create`)"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise StudyError(f"{path}: unreadable ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise StudyError(f"{path}: not an {FORMAT} file of version {VERSION}")
    try:
        key = doc["key"]
        refs = []
        for r in doc["references"]:
            cands = []
            for cid in r["candidates"]:
                k = key[cid]
                if k["role"] != "candidate" or k["reference"] != r["seq_id"] or k["method"] not in METHODS:
                    raise StudyError(f"{path}: the key of clip {cid} does not match its reference")
                cands.append(Candidate(cid, k["method"], k.get("source"), k.get("seed")))
            refs.append(Reference(str(r["seq_id"]), str(r["label"]), r["clip"], tuple(cands)))
        study = Study(int(doc["seed"]), tuple(refs), dict(doc.get("settings", {})), str(doc.get("created", "")))
    except (KeyError, TypeError, ValueError) as e:
        if isinstance(e, StudyError):
            raise
        raise StudyError(f"{path}: damaged ({type(e).__name__}: {e})") from None
    ids = [r.clip for r in study.references] + [c.clip for r in study.references for c in r.candidates]
    if len(set(ids)) != len(ids) or not all(isinstance(i, str) and CLIP_ID.fullmatch(i) for i in ids):
        raise StudyError(f"{path}: clip ids must be unique 16-digit hex names")
    missing = [i for i in ids if not (folder / CLIPS_DIR / f"{i}.json").is_file()]
    if missing:
        raise StudyError(f"{folder / CLIPS_DIR}: {len(missing)} clip files missing (e.g. {missing[0]}.json)")
    return study
