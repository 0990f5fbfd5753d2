"""Where an evaluation's references come from, and what it compares them with: the test split's
draw, a separate build's clips (less the training build's inputs and their near-duplicates), a
same-label train clip (retrieval) and the reference through the pose embedding alone."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import cast

import numpy as np

from animgan.core import skeleton as sk
from animgan.core.motion import Clip
from animgan.ops import kinematics


def label_of(clip: Clip, field: str) -> str | None:
    """The clip's value of the label field ("label": content/action, "style")."""
    return getattr(clip.provenance, field)


def known_label(clip: Clip, field: str) -> str:
    """The clip's `field` value, which an evaluation clip has (read_clips keeps only those)."""
    return cast(str, label_of(clip, field))  # an evaluation clip has one: read_clips keeps only those


def read_clips(shards: Path, field: str) -> tuple[list[Clip], dict]:
    """The real clips of a build that have a `field` value, and its manifest."""
    from animgan.pipeline.rows import table_to_clips
    from animgan.schemas import manifest as mf

    table = mf.read_table(shards)
    clips = [c for c in table_to_clips(table) if c.kind == "real" and label_of(c, field) is not None]
    return clips, mf.load(shards)


def choose_references(tests: list[Clip], n_refs: int, seed: int) -> list[Clip]:
    """Up to `n_refs` of `tests` drawn without replacement by `seed`, in their order (also the
    human study's references: `animgan study create`)."""
    rng = np.random.default_rng(seed)
    return [tests[i] for i in np.sort(rng.choice(len(tests), min(n_refs, len(tests)), replace=False))]


def retrieve(refs: list[Clip], train: list[Clip], field: str, rng: np.random.Generator) -> list[Clip]:
    """Per reference, a random clip of `train` with its `field` value (any train clip for a value
    no train clip has), never the reference itself: one `rng` draw per reference, in order."""
    by_label: dict[str | None, list[Clip]] = {}
    for c in train:
        by_label.setdefault(label_of(c, field), []).append(c)
    out = []
    for c in refs:
        pool = [d for d in by_label.get(label_of(c, field), []) if d.seq_id != c.seq_id] or train
        out.append(pool[int(rng.integers(len(pool)))])
    return out


def near_copies(candidates: list[Clip], train: list[Clip]) -> set[int]:
    """Indices of `candidates` that the build's near-duplicate rule (pipeline.duplicates: the
    fingerprint radius search, then the frame-by-frame fit; 3 cm within a collection, 5 cm
    across) pairs with a clip of `train`: the same take in other bytes, which a reference from
    another build must not be."""
    from animgan.pipeline import duplicates as dup

    clips = train + candidates
    pos = [kinematics.forward_kinematics(c.rotations, c.root_position) for c in clips]
    prints = [
        dup.Print(
            k,
            ("train:" if k < len(train) else "ref:") + c.provenance.source_sha256,
            c.n_frames,
            dup.fingerprint(p.reshape(len(p), -1), c.root_position),
            f"{c.provenance.source}\0{c.provenance.dataset}",
        )
        for k, (c, p) in enumerate(zip(clips, pos))
    ]
    pairs = dup.find(prints, lambda row: (pos[row].reshape(len(pos[row]), -1), clips[row].root_position))
    n = len(train)
    return {max(p["a"], p["b"]) - n for p in pairs if min(p["a"], p["b"]) < n <= max(p["a"], p["b"])}


def outside_references(
    references: str | Path, field: str, manifest: dict, known: set[str], fps: float, train: Sequence[Clip] = ()
) -> tuple[list[Clip], dict, dict]:
    """The real clips of a separate build that can serve as references: not made from an input
    of the training build (`manifest`, by content hash), with a `field` value in `known` (the
    labels the runs and the recogniser share, matched by name).  -> (clips, that build's
    manifest, counts left out).  A clip the near-duplicate rule pairs with a clip of `train`
    (the same take in other bytes) is left out too and counted."""
    other, other_m = read_clips(Path(references), field)
    from animgan.schemas import manifest as mf

    if mf.rate(other_m)[0] != fps:
        raise ValueError(f"{references}: built at {mf.rate(other_m)[0]:g} fps, the training data at {fps:g} fps")
    seen = {i.get("sha256") for i in manifest.get("inputs", [])}
    left_out = {"in_training_build": 0, "label_unknown_to_the_runs": 0, "near_duplicate_of_training": 0}
    keep = []
    for c in other:
        if c.provenance.source_sha256 in seen:
            left_out["in_training_build"] += 1
        elif label_of(c, field) not in known:
            left_out["label_unknown_to_the_runs"] += 1
        else:
            keep.append(c)
    copies = near_copies(keep, list(train))
    left_out["near_duplicate_of_training"] = len(copies)
    return [c for k, c in enumerate(keep) if k not in copies], other_m, left_out


def through_embedding(embedder, refs: list[Clip]) -> list | None:
    """Each reference encoded and decoded by the pose embedding (unit quaternions again, sign
    continuous, the reference's root), or None without an embedder."""
    if embedder is None:
        return None
    out = []
    for c in refs:
        rec_ = embedder.run(c.rotations.reshape(-1, sk.N_JOINTS, 4))[1].reshape(-1, sk.N_JOINTS, 4).astype(np.float64)
        rec_ /= np.maximum(np.linalg.norm(rec_, axis=-1, keepdims=True), 1e-9)
        out.append([(rec_, c.root_position.astype(np.float64))])
    return out
