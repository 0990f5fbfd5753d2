"""Synthetic hard negatives (paper, Implementation Details): implausible clips for the
discriminator, made from sampled real clips by joint rotation reversal, large random additive
rotation noise, or halfway bouncing (ops/augment.py).

Negatives keep their parent's split (train or val, so the discriminator can be validated on
val negatives; test is left alone) and their parent's label: `kind == "negative"` is what marks
them.  `training_pool` is the one place the trainer takes its real data from, so a negative can
never be trained on as real motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from animgan.core.motion import Clip
from animgan.ops import augment as aug
from animgan.pipeline.derived import child_clip
from animgan.pipeline.rows import clips_to_table, table_to_clips

OPERATORS: tuple[str, ...] = ("reverse_rotation", "large_noise", "bounce")
TRAINING_KINDS: tuple[str, ...] = ("real", "augmented")
MIN_BOUNCE_FRAMES = 5  # a bounce of fewer frames has no motion to reverse


@dataclass(frozen=True)
class NegativeOptions:
    fraction: float = 0.1  # of the real clips in `splits` ...
    count: int | None = None  # ... or exactly this many
    splits: tuple[str, ...] = ("train", "val")
    operators: tuple[str, ...] = OPERATORS
    noise_sigma_deg: float = 60.0
    reverse_joints: tuple[int, ...] | None = None  # default: every joint but the root


def make_negative(op: str, parent: Clip, rng: np.random.Generator, o: NegativeOptions, salt: str) -> Clip:
    if op == "reverse_rotation":
        rot, root, info = aug.reverse_rotation(parent.rotations, o.reverse_joints), parent.root_position, {}
    elif op == "large_noise":
        rot, root = aug.large_noise(parent.rotations, rng, o.noise_sigma_deg), parent.root_position
        info = {"sigma_deg": o.noise_sigma_deg}
    elif op == "bounce":
        (rot, root), info = aug.bounce(parent.rotations, parent.root_position), {}
    else:
        raise ValueError(f"unknown negative operator {op!r} (known: {OPERATORS})")
    return child_clip([parent], op, rot, root, salt, kind="negative", info=info)


def negatives(
    clips: list[Clip],
    seed: int,
    fraction: float | None = None,
    count: int | None = None,
    options: NegativeOptions | None = None,
) -> list[Clip]:
    """Hard negatives from a sample of the real clips in `options.splits` (without replacement
    while there are enough clips), each by a randomly chosen operator."""
    o = options or NegativeOptions()
    fraction = o.fraction if fraction is None else fraction
    count = o.count if count is None else count
    unknown = set(o.operators) - set(OPERATORS)
    if unknown or not o.operators:
        raise ValueError(f"unknown negative operators {sorted(unknown)} (known: {OPERATORS})")
    pool = [c for c in clips if c.kind == "real" and c.split in o.splits]
    if not pool:
        return []
    n = int(round(fraction * len(pool))) if count is None else int(count)
    rng = np.random.default_rng(seed)
    picks: np.ndarray | list[int] = (
        np.concatenate([rng.permutation(len(pool)) for _ in range(-(-n // len(pool)))])[:n] if n else []
    )
    out = []
    for i, p in enumerate(picks):
        parent = pool[int(p)]
        ops = [op for op in o.operators if op != "bounce" or parent.n_frames >= MIN_BOUNCE_FRAMES]
        if not ops:
            continue
        op = str(rng.choice(ops))
        out.append(make_negative(op, parent, rng, o, salt=f"{seed}:{i}"))
    return out


def negatives_table(table: pa.Table, seed: int, options: NegativeOptions | None = None) -> pa.Table:
    """The pipeline stage over shard rows: the input rows followed by the negative rows."""
    new = negatives(table_to_clips(table), seed, options=options)
    return pa.concat_tables([table, clips_to_table(new).cast(table.schema)]) if new else table


def _select(data: pa.Table | list[Clip], kinds: tuple[str, ...], split: str | None):
    if isinstance(data, pa.Table):
        mask = pc.is_in(data.column("kind"), value_set=pa.array(kinds))
        if split is not None:
            mask = pc.and_(mask, pc.equal(data.column("split"), split))
        return data.filter(mask)
    return [c for c in data if c.kind in kinds and (split is None or c.split == split)]


def training_pool(data: pa.Table | list[Clip], split: str | None = "train") -> pa.Table | list[Clip]:
    """The clips a generator or the discriminator's 'real' side may train on: kind real or
    augmented, of `split` (None: every split).  Same type out as in (table or clip list)."""
    return _select(data, TRAINING_KINDS, split)


def negative_pool(data: pa.Table | list[Clip], split: str | None = "train") -> pa.Table | list[Clip]:
    """The hard negatives of `split`, for the discriminator's 'fake' side."""
    return _select(data, ("negative",), split)
