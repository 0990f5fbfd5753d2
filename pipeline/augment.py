"""Cluster-driven data augmentation (paper, Implementation Details, "Data Augmentation").

The train clips are clustered by their pose embedding; the most under-represented cluster gets a
new clip made from one of its members by mutate / crossover / halve / mirror (ops/augment.py).
The number of clusters grows step by step (k0, k0 + k_step, ... up to k_max) and every round
re-clusters the pool including the clips made so far, so augmentation first evens out coarse
groups and then finer ones.

Decisions:
- A clip's embedding for clustering is the mean and the standard deviation over time of its
  per-frame pose codes (what poses it holds and how much it moves), z-scored per feature.
- Parents are real train clips only.  Augmented clips count towards cluster sizes but are never
  parents (mirror of a mirror is the original; halve of a halve a quarter), and val/test clips
  are never touched, so nothing leaks out of the train split.
- Crossover partners come from the same cluster; the under-represented clip gives the lower body
  and root (and so is parents[0], whose label, style and provenance the child takes), the partner
  the upper body.  A composite has no true description, so its `text` is left empty.
- Mirror swaps the words left/right in label, style and text.
- Within a round the child is counted in its parent's cluster (it is a small change of a member);
  the next round's re-clustering places it properly.  This embeds each round's clips in one call.
- Rounds are small (5 % of the real clips by default) so the clustering that steers the choice
  is redone often; k_max defaults to sqrt(n / 2) so a small corpus is not cut into clusters of
  one or two; a parent has at most `max_children` children, so a one-clip outlier cluster is
  not flooded with near-copies of one clip; halve and mirror are used once per parent (a second
  use would repeat a clip).
- Every child is re-normalised (ops.clips.normalise: origin, facing +Z, feet on the ground).
- Adding can only raise small clusters, never shrink a large one: the smallest/largest ratio
  reachable is bounded by the budget (max_ratio, max_new).  Children that leave their parent's
  distribution (on Bandai-Namco, halved clips under a PCA embedding) form clusters of their own
  in the final clustering, which then hold no real clip ("before" size 0).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import numpy as np
import pyarrow as pa
from sklearn.cluster import KMeans, MiniBatchKMeans
from sklearn.preprocessing import StandardScaler

from animgan.core.motion import Clip
from animgan.ops import augment as aug
from animgan.pipeline.derived import child_clip
from animgan.pipeline.rows import clips_to_table, table_to_clips

Embed = Callable[[np.ndarray], np.ndarray]
OPERATORS: tuple[str, ...] = ("mutate", "crossover", "halve", "mirror")
_ONCE_PER_PARENT = {"halve", "mirror"}  # deterministic: a second use would duplicate a clip
EMBED_BATCH_FRAMES = 65536


@dataclass(frozen=True)
class AugmentOptions:
    k0: int = 4  # clusters in the first round
    k_step: int = 2  # clusters added each round ...
    k_max: int | None = None  # ... up to this many (default: sqrt(n / 2) of the pool, 4..64)
    max_ratio: float = 0.5  # add at most this many clips per real train clip
    max_new: int | None = None  # and at most this many in all
    per_round: int | None = None  # clips per round before re-clustering (default: 5 % of the real)
    target_ratio: float = 0.6  # stop once smallest/largest cluster >= this at k_max
    max_rounds: int = 200
    operators: tuple[str, ...] = OPERATORS
    max_children: int | None = 8  # per parent: an outlier cluster of one clip is not flooded with
    # near-copies of it (None: no cap)
    mutate_sigma_deg: float = 5.0
    mutate_smooth_frames: float = 2.0
    n_init: int = 4
    minibatch_above: int = 20000  # MiniBatchKMeans for pools larger than this


# ---- embedding and clustering -----------------------------------------------------------------


def _batches(lengths: np.ndarray, max_frames: int) -> list[tuple[int, int]]:
    """Consecutive clip ranges of at most max_frames frames each (a longer clip goes alone)."""
    out, start, total = [], 0, 0
    for i, n in enumerate(lengths):
        if total and total + n > max_frames:
            out.append((start, i))
            start, total = i, 0
        total += int(n)
    out.append((start, len(lengths)))
    return out


def clip_features(clips: list[Clip], embed: Embed, batch_frames: int = EMBED_BATCH_FRAMES) -> np.ndarray:
    """Per clip: mean and std over time of its pose codes, (n, 2 D).  Frames go to `embed` in
    batches of whole clips, so memory stays bounded on a large corpus."""
    if not clips:
        return np.zeros((0, 0))
    lengths = np.array([c.n_frames for c in clips], dtype=np.int64)
    parts = []
    for a, b in _batches(lengths, batch_frames):
        rot = np.concatenate([np.asarray(c.rotations, np.float32) for c in clips[a:b]])
        codes = np.asarray(embed(rot), np.float64)
        if codes.ndim != 2 or len(codes) != len(rot):
            raise ValueError(f"embed returned shape {codes.shape} for {len(rot)} frames")
        starts = np.concatenate([[0], np.cumsum(lengths[a:b])[:-1]])
        n = lengths[a:b, None].astype(np.float64)
        mean = np.add.reduceat(codes, starts, axis=0) / n
        sq = np.add.reduceat(codes * codes, starts, axis=0) / n
        parts.append(np.concatenate([mean, np.sqrt(np.maximum(sq - mean * mean, 0.0))], axis=1))
    return np.concatenate(parts)


def cluster(
    features: np.ndarray, k: int, seed: int, options: AugmentOptions, fit_rows: int | None = None
) -> np.ndarray:
    """KMeans labels of z-scored features (fixed n_init and random_state: deterministic).
    With `fit_rows`, scaler and clusters are fitted on the first fit_rows rows only and the rest
    are assigned to the nearest of those clusters."""
    fit = features if fit_rows is None else features[:fit_rows]
    scaler = StandardScaler().fit(fit)
    if len(fit) > options.minibatch_above:
        model = MiniBatchKMeans(k, n_init=options.n_init, random_state=seed, batch_size=4096)
    else:
        model = KMeans(k, n_init=options.n_init, random_state=seed)
    model.fit(scaler.transform(fit))
    return model.predict(scaler.transform(features))


def normalised_entropy(sizes: np.ndarray) -> float:
    """Shannon entropy of the cluster distribution over log(k): 1 = perfectly balanced."""
    sizes = np.asarray(sizes, dtype=np.float64)
    if len(sizes) < 2 or sizes.sum() == 0:
        return 1.0
    p = sizes[sizes > 0] / sizes.sum()
    return float(-(p * np.log(p)).sum() / np.log(len(sizes)))


def balance(sizes: np.ndarray) -> dict:
    sizes = np.asarray(sizes)
    return {
        "sizes": [int(s) for s in sizes],
        "entropy": round(normalised_entropy(sizes), 4),
        "min_max_ratio": round(float(sizes.min() / max(sizes.max(), 1)), 4),
    }


# ---- making one clip --------------------------------------------------------------------------


def apply_operator(
    op: str, a: Clip, b: Clip | None, rng: np.random.Generator, options: AugmentOptions, salt: str
) -> Clip:
    """Child of `a` by `op` (`b`: the crossover partner that gives the upper body)."""
    if op == "mutate":
        rot = aug.mutate(a.rotations, rng, options.mutate_sigma_deg, options.mutate_smooth_frames)
        return child_clip([a], op, rot, a.root_position, salt, info={"sigma_deg": options.mutate_sigma_deg})
    if op == "halve":
        return child_clip([a], op, aug.halve(a.rotations), a.root_position, salt)
    if op == "mirror":
        rot, root = aug.mirror(a.rotations, a.root_position)
        return child_clip([a], op, rot, root, salt)
    if op == "crossover":
        assert b is not None
        n = min(a.n_frames, b.n_frames)
        lo = int(rng.integers(0, a.n_frames - n + 1))  # a window in the longer of the two
        up = int(rng.integers(0, b.n_frames - n + 1))
        rot, root = aug.crossover(
            b.rotations, b.root_position, a.rotations, a.root_position, start_a=up, start_b=lo, n_frames=n
        )
        info = {
            "lower_body_from": a.seq_id,
            "upper_body_from": b.seq_id,
            "lower_body_start_frame": lo,
            "upper_body_start_frame": up,
            "upper_body_label": b.provenance.label,
        }
        return child_clip([a, b], op, rot, root, salt, start_offset=lo, info=info, text=[])
    raise ValueError(f"unknown augmentation operator {op!r}")


# ---- the stage --------------------------------------------------------------------------------


def k_max_for(n: int, options: AugmentOptions) -> int:
    """The largest cluster count: the option, or the sqrt(n / 2) rule of thumb (kept within
    k0..64) so a small corpus is not cut into clusters of one or two clips."""
    if options.k_max is not None:
        return max(options.k_max, 1)
    return int(np.clip(round(math.sqrt(n / 2)), options.k0, 64))


def _k_schedule(k0: int, k_max: int, k_step: int) -> list[int]:
    return [k for k in range(min(k0, k_max), k_max, max(k_step, 1))] + [k_max]


def augment(
    clips: list[Clip], embed: Embed, seed: int, options: AugmentOptions | None = None
) -> tuple[list[Clip], dict]:
    """New augmented clips (kind "augmented", split "train") and a balance report.

    `embed(rotations (N, 21, 4) float32) -> (N, D)` is the pose embedding.  The report's
    before/after cluster sizes are counted on the same final clustering of real + augmented train
    clips: before = real clips only."""
    o = options or AugmentOptions()
    unknown = set(o.operators) - set(OPERATORS)
    if unknown or not o.operators:
        raise ValueError(f"unknown augmentation operators {sorted(unknown)} (known: {OPERATORS})")
    rng = np.random.default_rng(seed)
    real = [c for c in clips if c.kind == "real" and c.split == "train"]
    earlier = [c for c in clips if c.kind == "augmented" and c.split == "train"]
    n_real = len(real)
    taken = {c.seq_id for c in clips}
    budget = int(math.floor(o.max_ratio * n_real))
    if o.max_new is not None:
        budget = min(budget, o.max_new)
    k_max = k_max_for(n_real + len(earlier), o)
    schedule = _k_schedule(o.k0, k_max, o.k_step)
    # small rounds: the clustering is redone often, so the counts steering the choice stay fresh
    per_round = o.per_round or max(1, math.ceil(0.05 * n_real))
    feats = clip_features(real + earlier, embed) if real else np.zeros((0, 0))
    children = np.zeros(n_real, dtype=np.int64)
    used: set[tuple[str, ...]] = set()
    new: list[Clip] = []
    rounds: list[dict] = []
    ops_count: Counter = Counter()

    rnd = 0
    while real and len(new) < budget and rnd < o.max_rounds:
        k = min(schedule[min(rnd, len(schedule) - 1)], len(feats))
        labels = cluster(feats, k, seed + rnd, o)
        sizes = np.bincount(labels, minlength=k).astype(np.float64)
        state = balance(sizes)
        if k == min(k_max, len(feats)) and state["min_max_ratio"] >= o.target_ratio:
            break
        real_labels = labels[:n_real]
        blocked = np.bincount(real_labels, minlength=k) == 0  # no parent to draw from
        made: list[Clip] = []
        while len(made) < min(per_round, budget - len(new)) and not blocked.all():
            c = int(np.argmin(np.where(blocked, np.inf, sizes)))
            members = np.flatnonzero(real_labels == c)
            child = _make_one(members, real, children, used, taken, rng, o, f"{seed}:{len(new) + len(made)}")
            if child is None:
                blocked[c] = True  # nothing new can come from it
                continue
            made.append(child)
            ops_count[child.operator] += 1
            sizes[c] += 1
        rounds.append({"round": rnd, "k": k, "added": len(made), **{x: state[x] for x in ("entropy", "min_max_ratio")}})
        if not made:
            break
        new += made
        feats = np.concatenate([feats, clip_features(made, embed)])
        rnd += 1

    report = _report(real, earlier + new, feats, k_max, seed, o, new)
    report.update(rounds=rounds, operators=dict(sorted(ops_count.items())), budget=budget)
    return new, report


def _make_one(
    members: np.ndarray,
    real: list[Clip],
    children: np.ndarray,
    used: set,
    taken: set[str],
    rng: np.random.Generator,
    o: AugmentOptions,
    salt: str,
) -> Clip | None:
    """One child from a cluster's real members: the least-used member, a random operator that
    gives something new.  None when nothing new can come from the cluster."""
    shuffled = members[rng.permutation(len(members))]  # ties broken at random
    order = shuffled[np.argsort(children[shuffled], kind="stable")]
    if o.max_children is not None:
        order = order[children[order] < o.max_children]
    for i in order:  # least-used first
        options = []
        for op in o.operators:
            if op in _ONCE_PER_PARENT and (op, real[i].seq_id) in used:
                continue
            if op == "crossover":
                partners = [j for j in order if j != i and ("crossover", real[i].seq_id, real[j].seq_id) not in used]
                if not partners:
                    continue
            options.append(op)
        if not options:
            continue
        op = str(rng.choice(options))
        partner = None
        if op == "crossover":
            partner = int(rng.choice(partners))
            used.add(("crossover", real[i].seq_id, real[partner].seq_id))
        elif op in _ONCE_PER_PARENT:
            used.add((op, real[i].seq_id))
        child = apply_operator(op, real[i], None if partner is None else real[partner], rng, o, salt)
        if child.seq_id in taken:
            continue
        taken.add(child.seq_id)
        children[i] += 1
        if partner is not None:
            children[partner] += 1
        return child
    return None


def _before_after(labels: np.ndarray, n_real: int, k: int) -> dict:
    out: dict = {}
    for when, sizes in (
        ("before", np.bincount(labels[:n_real], minlength=k)),
        ("after", np.bincount(labels, minlength=k)),
    ):
        b = balance(sizes)
        out[f"sizes_{when}"], out[f"entropy_{when}"] = b["sizes"], b["entropy"]
        out[f"min_max_ratio_{when}"] = b["min_max_ratio"]
    return out


def _report(
    real: list[Clip],
    augmented: list[Clip],
    feats: np.ndarray,
    k_max: int,
    seed: int,
    o: AugmentOptions,
    new: list[Clip],
) -> dict:
    """Balance before (real) and after (real + augmented) on one final clustering of both (as the
    rounds cluster): sizes_*, entropy_* (normalised, 1 = even) and min_max_ratio_* (smallest /
    largest cluster); `real_fit` holds the same for clusters fitted on the real clips alone."""
    out: dict = {
        "n_real_train": len(real),
        "n_augmented": len(new),
        "seed": seed,
        "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(o).items()},
    }
    if len(feats) >= 2:
        k = min(k_max, len(feats))
        n = len(real)
        # more restarts than a round uses: the one clustering the card reports should be the
        # best KMeans finds, not one seed's local optimum
        final = replace(o, n_init=max(o.n_init, 10))
        out["k"] = k
        out.update(_before_after(cluster(feats, k, seed + 10_000, final), n, k))
        # the same on clusters of the real clips alone, augmented clips assigned to the nearest:
        # how the real distribution's modes were filled, whatever new modes augmentation made
        if n >= k:
            out["real_fit"] = _before_after(cluster(feats, k, seed + 10_000, final, fit_rows=n), n, k)
    labels_before = Counter(c.provenance.label for c in real)
    labels_after = labels_before + Counter(c.provenance.label for c in augmented)
    out["labels_before"] = {str(k): v for k, v in sorted(labels_before.items(), key=lambda kv: str(kv[0]))}
    out["labels_after"] = {str(k): v for k, v in sorted(labels_after.items(), key=lambda kv: str(kv[0]))}
    out["label_entropy_before"] = round(normalised_entropy(np.array(list(labels_before.values()))), 4)
    out["label_entropy_after"] = round(normalised_entropy(np.array(list(labels_after.values()))), 4)
    return out


def augment_table(
    table: pa.Table, embed: Embed, seed: int, options: AugmentOptions | None = None
) -> tuple[pa.Table, dict]:
    """The pipeline stage over shard rows: the input rows followed by the augmented rows."""
    new, report = augment(table_to_clips(table), embed, seed, options)
    if not new:
        return table, report
    return pa.concat_tables([table, clips_to_table(new).cast(table.schema)]), report
