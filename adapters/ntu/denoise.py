"""NTU's noisy-body filter: a file's body blocks grouped into one track per bodyID, and ghost
bodies dropped by SGN's rules (each drop kept with its rule)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from animgan.formats.ntu_skeleton import Skeleton

# Noisy-body filter (microsoft/SGN, data/ntu/get_raw_denoised_data.py).
NOISE_LEN_FRAMES = 11  # rule "length": a bodyID seen in <= 11 frames is noise
SPREAD_WIDTH_RATIO = 0.8  # a frame is noisy when x-spread > 0.8 * y-spread (wider than tall)
SPREAD_NOISY_RATIO = 0.69754  # rule "spread": drop a bodyID with >= this fraction of noisy frames
MAX_ACTORS = 2


@dataclass
class Body:
    """One tracking id over the frames it is seen in."""

    body_id: str
    frames: np.ndarray  # (n,) increasing frame indices
    xyz: np.ndarray  # (n, 25, 3) camera space, metres
    state: np.ndarray  # (n, 25) 0 not tracked, 1 inferred, 2 tracked
    motion: float  # sum over x, y, z of the variance of all its joint coordinates

    @property
    def span(self) -> tuple[int, int]:
        return int(self.frames[0]), int(self.frames[-1])


@dataclass
class Dropped:
    body: Body
    rule: str
    detail: str

    def message(self) -> str:
        a, b = self.body.span
        return (
            f"NTU noise filter dropped body {self.body.body_id} (frames {a}-{b}, "
            f"{len(self.body.frames)} present) by the {self.rule} rule: {self.detail}"
        )


def _motion(xyz: np.ndarray) -> float:
    return float(np.sum(np.var(xyz.reshape(-1, 3), axis=0)))


def group_bodies(skel: Skeleton) -> tuple[list[Body], list[str]]:
    """Blocks -> bodies by tracking id, in order of first appearance."""
    warnings: list[str] = []
    ids, first, inverse = np.unique(skel.body_ids, return_index=True, return_inverse=True)
    # A tracking id twice in one frame is corrupt: keep its first block there.
    key = inverse.astype(np.int64) * (skel.n_frames + 1) + skel.frames
    _, keep = np.unique(key, return_index=True)
    if len(keep) < len(key):
        warnings.append(f"{len(key) - len(keep)} repeated body block(s) (same bodyID twice in a frame) ignored")
    keep = np.sort(keep)
    bodies = []
    for u in np.argsort(first):  # one iteration per person, not per frame
        rows = keep[inverse[keep] == u]
        xyz = skel.joints[rows, :, :3]
        bodies.append(Body(str(ids[u]), skel.frames[rows], xyz, skel.joints[rows, :, 11].astype(np.int8), _motion(xyz)))
    return bodies, warnings


def denoise(bodies: list[Body]) -> tuple[list[tuple[Body, int]], list[Dropped]]:
    """SGN's filter: length rule, spread rule, then motion ranking into at most two actors.

    Returns the kept bodies with their actor number (1 = most motion) and the dropped ones.  A
    file with one body is never filtered (as in SGN).  Unlike SGN's placeholder interval [0, 0],
    actor 2 starts with no span, so the first body overlapping actor 1 becomes actor 2."""
    if len(bodies) <= 1:
        return [(b, 1) for b in bodies], []
    dropped = [
        Dropped(b, "length", f"present in {len(b.frames)} <= {NOISE_LEN_FRAMES} frames")
        for b in bodies
        if len(b.frames) <= NOISE_LEN_FRAMES
    ]
    alive = [b for b in bodies if len(b.frames) > NOISE_LEN_FRAMES]
    if len(alive) > 1:
        for b in list(alive):
            if len(alive) == 1:
                break
            width = np.ptp(b.xyz[..., 0], axis=1)
            height = np.ptp(b.xyz[..., 1], axis=1)
            noisy = width > SPREAD_WIDTH_RATIO * height
            ratio = float(noisy.mean())
            if ratio >= SPREAD_NOISY_RATIO:
                alive.remove(b)
                dropped.append(
                    Dropped(
                        b,
                        "spread",
                        f"{ratio:.0%} of its frames are wider than tall "
                        f"(x-spread > {SPREAD_WIDTH_RATIO} y-spread; limit {SPREAD_NOISY_RATIO})",
                    )
                )
            elif ratio > 0:
                b.motion = min(b.motion, _motion(b.xyz[~noisy]))
    ranked = sorted(alive, key=lambda b: -b.motion)
    kept: list[tuple[Body, int]] = []
    spans: list[list[int]] = []
    for rank, b in enumerate(ranked):
        s, e = b.span
        for actor, span in enumerate(spans, start=1):
            if min(span[1], e) - max(span[0], s) <= 0:  # SGN's no-overlap test
                span[0], span[1] = min(span[0], s), max(span[1], e)
                kept.append((b, actor))
                break
        else:
            if len(spans) < MAX_ACTORS:
                spans.append([s, e])
                kept.append((b, len(spans)))
            else:
                dropped.append(
                    Dropped(
                        b,
                        "motion-rank",
                        f"motion rank {rank + 1} overlaps both actors' frame spans (at most two actors are kept)",
                    )
                )
    return kept, dropped
