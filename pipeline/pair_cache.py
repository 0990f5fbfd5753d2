"""The near-duplicate check's answers kept between builds (OUT/.parts/pairs.sealed), so a rebuild
checks only the pairs it has not checked before: a no-op rebuild of the 877 shared BVH files
spent 3.4 of its 5 s re-verifying 8,906 candidate pairs.

A pair's answer (pose, root, offset: pipeline.pair_check.check) depends on nothing but its two
clips' frames, its tolerance and the check's code, so it is stored under exactly those: each
clip's key is the SHA-256 of the joint positions and root it is checked on (parts.plan_info,
taken in the worker that made them), and the file names the check it came from (check_id: the
SHA-256 of pair_check.py, its tolerances as they stand, numpy's version and the machine type).  Any other check, or a clip whose frames
moved by a bit, finds no answer and is checked again.  The file is private to the build (never
read by users), written whole (temporary name, rename) and sealed like a part; a file that cannot
be read, whose seal fails, or of another check is ignored: the worst it can cost is the check it
would have saved.
"""

from __future__ import annotations

import hashlib
import json
import platform
from functools import lru_cache
from pathlib import Path

import numpy as np

from animgan.core.files import read_sealed, write_sealed
from animgan.pipeline import pair_check
from animgan.pipeline.duplicates import Answer, Job, Print

NAME = "pairs.sealed"  # JSON, a newline, its SHA-256 (not a .part: no input's)


@lru_cache(maxsize=1)
def _code() -> str:
    h = hashlib.sha256(Path(pair_check.__file__).read_bytes())
    h.update(f"\0{np.__version__}\0{platform.machine()}".encode())
    return h.hexdigest()


def check_id() -> str:
    """What the answers were computed by: the check's source, its tolerances and limits as they
    stand (a caller may set them), numpy's version and the machine type (another SIMD unit may
    round a sum differently)."""
    limits = {k: v for k, v in vars(pair_check).items() if k.isupper()}
    return hashlib.sha256(f"{_code()}{sorted(limits.items())!r}".encode()).hexdigest()


def clip_key(joint_positions: np.ndarray, root: np.ndarray) -> str:
    """A clip's key: the SHA-256 of the float32 frames the check reads of it."""
    h = hashlib.sha256(np.ascontiguousarray(joint_positions, "<f4").tobytes())
    h.update(np.ascontiguousarray(root, "<f4").tobytes())
    return h.hexdigest()[:32]


def _key(prints: list[Print], job: Job) -> str | None:
    a, b, tol = job
    ka, kb = prints[a].clip_key, prints[b].clip_key
    return f"{ka}:{kb}:{tol!r}" if ka and kb else None


def load(path: Path, prints: list[Print], todo: list[Job]) -> list[Answer | None]:
    """The stored answer of each job, None where there is none (or no usable file)."""
    stored = _read(path)
    out: list[Answer | None] = []
    for job in todo:
        got = stored.get(_key(prints, job))
        if isinstance(got, list) and len(got) == 3 and all(isinstance(v, float) for v in got):
            out.append((got[0], got[1], got[2]))
        else:
            out.append(None)
    return out


def _read(path: Path) -> dict:
    """The answers of an intact file of this check (its seal: the SHA-256 of the JSON before it,
    as parts have one), else none."""
    body = read_sealed(path)
    if body is None:
        return {}
    try:
        doc = json.loads(body)
    except ValueError:
        return {}
    ok = isinstance(doc, dict) and doc.get("check") == check_id() and isinstance(doc.get("answers"), dict)
    return doc["answers"] if ok else {}


def save(path: Path, prints: list[Print], todo: list[Job], answers: list[Answer]) -> None:
    """This build's answers (only: the file holds no pair the build did not check), sealed."""
    stored = {}
    for job, answer in zip(todo, answers):
        key = _key(prints, job)
        if key is not None:
            stored[key] = [float(v) for v in answer]
    # infinite errors (pairs given up) are written as Infinity, which json reads back as inf
    body = json.dumps({"check": check_id(), "answers": stored}, separators=(",", ":"), allow_nan=True).encode()
    write_sealed(path, body)
