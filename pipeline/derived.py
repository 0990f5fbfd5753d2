"""A derived clip (augmented or a hard negative) from its parents: re-normalised, its id from its
parents and operator, and a row that says where it came from (lineage, whose label it carries)."""

from __future__ import annotations

import re
from dataclasses import replace
from typing import overload

import numpy as np

from animgan.core.motion import Clip
from animgan.ops import clips as clipops
from animgan.pipeline.rows import derived_id

# whole words only ('bright' stays), but '_' and '-' separate words ('left_hand', 'turn-left')
_SIDE = re.compile(r"(?<![a-z])(left|right)(?![a-z])", re.IGNORECASE)


@overload
def swap_sides(s: str) -> str: ...
@overload
def swap_sides(s: None) -> None: ...
def swap_sides(s: str | None) -> str | None:
    """'raise left hand' -> 'raise right hand' (case kept), for mirrored clips."""
    if s is None:
        return None

    def flip(m: re.Match) -> str:
        w = m.group(0)
        new = "right" if w.lower() == "left" else "left"
        return new.upper() if w.isupper() else new.capitalize() if w[0].isupper() else new

    return _SIDE.sub(flip, s)


def child_clip(
    parents: list[Clip],
    operator: str,
    rotations: np.ndarray,
    root: np.ndarray,
    salt: str,
    kind: str = "augmented",
    start_offset: int = 0,
    info: dict | None = None,
    text: list[str] | None = None,
) -> Clip:
    """A derived clip: re-normalised, id from its parents and operator, provenance of parents[0].
    Its row says so: meta `label_from` is the parent whose label, style and subject it carries,
    and a crossover of two differently labelled parents is tagged `mixed-labels`."""
    rot, pos = clipops.normalise(np.asarray(rotations, np.float64), np.asarray(root, np.float64))
    p = parents[0]
    ids = [c.seq_id for c in parents]
    key = "augmented_from" if kind == "augmented" else "negative_of"
    meta = {**p.provenance.meta, key: ids, kind: {"operator": operator, **(info or {})}, "label_from": p.seq_id}
    mixed = len({c.provenance.label for c in parents}) > 1
    prov = replace(
        p.provenance,
        meta=meta,
        text=list(p.provenance.text if text is None else text),
        tags=list(p.provenance.tags) + (["mixed-labels"] if mixed else []),
    )
    if operator == "mirror":
        prov = replace(
            prov, label=swap_sides(prov.label), style=swap_sides(prov.style), text=[swap_sides(t) for t in prov.text]
        )
    return Clip(
        seq_id=derived_id(ids, operator, salt),
        rotations=rot.astype(np.float32),
        root_position=pos.astype(np.float32),
        start_time=float(p.start_time + start_offset / p.fps),
        clip_index=p.clip_index,
        n_clips_in_take=p.n_clips_in_take,
        source_fps=p.source_fps,
        provenance=prov,
        fps=p.fps,
        kind=kind,
        derived_from=ids,
        operator=operator,
        split=p.split,
    )
