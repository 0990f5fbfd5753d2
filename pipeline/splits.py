"""Group-disjoint train/val/test splits for a whole build.

A split is assigned to a group of takes, never to a file: rows that share a take (the same
performance re-exported, the camera views of one NTU performance, the tracks of one file), a
subject (under the `subject` and `official` rules) or a near-duplicate set (pipeline.duplicates)
are one group, so no performer and no motion sits on both sides of an evaluation.  A group's
split is the source's official one where it has one (`official`: NTU RGB+D cross-subject, from
its published training-subject list: test otherwise, val drawn from the training subjects;
HumanML3D's train/val/test lists as they are), else
80/10/10 by a hash of the group's key: deterministic, independent of the worker count, and keyed
on identity (names, subjects), not bytes, so re-saving a file does not move it.  A small build
whose hashing leaves val or test empty moves the nearest hashed group there (see _fill_empty).
Adding inputs that link existing groups (a new format of a known take) can rename, and so move,
the joined group: splits are stable for a fixed set of inputs, not across every addition.

Rules (`--split-by`): `official` (official split, else subject, else take), `subject` (subject
where known, else take), `take` (the take alone).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from animgan.core.motion import SPLIT_SHARES as SPLITS

RULES = ("official", "subject", "take")
TRAIN_AND_VAL = "train+val"
DEFAULT_RULE = "official"
# NTU has train/test only: the share of its training subjects (by subject hash) that becomes val,
# so val is ~10% of the whole as elsewhere (0.1 / 0.8 of the training side... rounded to 1/9).
NTU_VAL_SHARE = 1.0 / 9.0
_SUFFIXES = re.compile(r"(_mmm\.xml|\.xml|\.bvh|\.csv|\.c3d|\.skeleton|\.json|\.[a-z0-9]{2,4})$", re.I)


@dataclass
class Take:
    """What decides one row's group: its take, its subject, an official split."""

    take: str
    subject: str | None = None
    # the source's benchmark split: "train", "val" or "test" as its lists say, or TRAIN_AND_VAL
    # (a benchmark with train and test only: val is drawn from its training side)
    official: str | None = None
    links: list[str] = field(default_factory=list)


def take_of(source: str, dataset: str, source_path: str, subject: str | None, meta: dict, rule: str) -> Take:
    """The grouping keys of one row (see the module docstring)."""
    if source == "ntu" and {"setup", "performer", "replication", "action"} <= meta.keys():
        # the three Kinect views of one performance are one take: the camera is left out
        take = f"{dataset}:S{meta['setup']:03d}P{meta['performer']:03d}R{meta['replication']:03d}A{meta['action']:03d}"
    elif isinstance(meta.get("take_id"), str) and meta["take_id"]:
        take = f"{dataset}:take:{meta['take_id']}"  # declared by a sidecar ("take")
    elif source == "openpose" and meta.get("frame_files"):
        take = f"{dataset}:take:{Path(source_path).parent.name}"  # a folder of frame files
    else:
        take = f"{dataset}:take:{_SUFFIXES.sub('', Path(source_path).name).lower()}"
    official = None
    if rule == "official":
        if meta.get("official_split") in ("train", "val", "test"):  # a source's own lists (HumanML3D)
            official = meta["official_split"]
        elif meta.get("xsub_split") in ("train", "test"):  # NTU: val is drawn from train
            official = "test" if meta["xsub_split"] == "test" else TRAIN_AND_VAL
    return Take(
        take=take, subject=f"{dataset}:subject:{subject}" if subject and rule != "take" else None, official=official
    )


def unit(key: str) -> float:
    return int(hashlib.sha256(key.encode()).hexdigest()[:8], 16) / 2**32


def hashed_split(key: str, splits=SPLITS) -> str:
    u = unit(key)
    return next(name for name, hi in splits if u < hi)


def _fill_empty(u: dict[int, float], split_of: dict[int, str], fixed: set[int]) -> None:
    """A small build whose hashing left val or test empty: the hashed group nearest that split's
    share moves there (deterministic; a build of three or more groups always has all three
    splits, since an empty val or test split is a trap for every trainer and evaluation)."""
    if len(u) < 3:
        return
    lo = 0.0
    for name, hi in SPLITS:
        if name != "train" and name not in split_of.values():
            free = [g for g, s in split_of.items() if s == "train" and g not in fixed]
            if sum(1 for s in split_of.values() if s == "train") > 1 and free:
                mid = 0.5 * (lo + hi)
                split_of[min(free, key=lambda g: (abs(u[g] - mid), g))] = name
        lo = hi


class _Groups:
    """Union-find over row indices."""

    def __init__(self, n: int):
        self.parent = list(range(n))

    def find(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def assign(takes: list[Take], duplicate_pairs: Sequence[tuple[int, int]] = ()) -> tuple[list[str], dict]:
    """The split of every row, and a summary (groups, clips per split, official splits used)."""
    uf = _Groups(len(takes))
    first: dict[str, int] = {}
    for i, t in enumerate(takes):
        for key in (t.take, t.subject):
            if key is None:
                continue
            if key in first:
                uf.union(first[key], i)
            else:
                first[key] = i
    for a, b in duplicate_pairs:
        uf.union(a, b)
    members: dict[int, list[int]] = {}
    for i in range(len(takes)):
        members.setdefault(uf.find(i), []).append(i)
    split = [""] * len(takes)
    u: dict[int, float] = {}
    group_split: dict[int, str] = {}
    official: set[int] = set()
    for g, rows in members.items():
        key = min(takes[i].take for i in rows)  # the group's name: stable under row order
        officials = {takes[i].official for i in rows} - {None}
        if officials:
            official.add(g)
            if "test" in officials:  # a group any list puts in test is test: nothing of it trains
                group_split[g] = "test"
            elif "val" in officials:
                group_split[g] = "val"
            elif "train" in officials:
                group_split[g] = "train"
            else:
                group_split[g] = (
                    "val" if hashed_split(key, (("val", NTU_VAL_SHARE), ("train", 1.0))) == "val" else "train"
                )
        else:
            u[g] = unit(key)
            group_split[g] = hashed_split(key)
    _fill_empty(u, group_split, official)
    for g, rows in members.items():
        for i in rows:
            split[i] = group_split[g]
    summary = {"groups": len(members), "official_groups": len(official), "clips": dict(Counter(split))}
    return split, summary


def meta_of(meta_json: str | None) -> dict:
    try:
        m = json.loads(meta_json or "{}")
    except ValueError:
        return {}
    return m if isinstance(m, dict) else {}
