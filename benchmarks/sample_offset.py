"""`python -m benchmarks.sample_offset OUT RUN [RUN ...] [--refs 20] [--samples 8]`: how much of a
generator's distance to its reference is an offset every sample shares, and how much is variation.

For each run, `--samples` samples of each of the first `--refs` test references (drawn as
`animgan evaluate` draws them, seed 0) are compared with the reference on hip-relative FK
positions (`model.novelty.distance`): the mean distance of a sample, the mean distance between
two samples (spread), and the distance of the samples' mean pose to the reference (the offset),
in total and per body part.  Independent variation of a sample around its reference gives a
spread of about 1.4 x the distance and an offset of about distance / sqrt(samples); an offset
above that is an error every sample makes (issue 33).  Prints one line per run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from animgan.model import novelty as nv
from animgan.model.references import choose_references, read_clips
from animgan.model.sampler import Sampler
from animgan.schemas import manifest as mf


def offsets(run: Path, refs: list, samples: int) -> dict[str, float]:
    sampler = Sampler(run)
    dist, spread, offset = [], [], []
    parts: dict[str, list[float]] = {k: [] for k in nv.PARTS}
    for i, ref in enumerate(refs):
        hr = np.stack([nv.hip_relative(r, p) for r, p in sampler.sample(ref, samples, 1000 + i)])
        target = nv.hip_relative(ref.rotations, ref.root_position)
        mean = hr.mean(axis=0)
        dist.append(np.mean([nv.distance(h, target) for h in hr]))
        spread.append(np.mean([nv.distance(hr[a], hr[a + 1]) for a in range(0, samples - 1, 2)]))
        offset.append(nv.distance(mean, target))
        for name, joints in nv.PARTS.items():
            parts[name].append(nv.distance(mean, target, joints))
    out = {"distance": float(np.mean(dist)), "spread": float(np.mean(spread)), "offset": float(np.mean(offset))}
    return out | {f"offset_{k}": float(np.mean(v)) for k, v in parts.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.sample_offset", description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path, help="the data set the runs were trained on")
    p.add_argument("runs", type=Path, nargs="+")
    p.add_argument("--refs", type=int, default=20)
    p.add_argument("--samples", type=int, default=8)
    a = p.parse_args(argv)
    if a.samples < 2:
        p.error("--samples must be at least 2 (the spread compares two)")
    clips, _ = read_clips(mf.snapshot(a.out), "label")
    refs = choose_references([c for c in clips if c.split == "test"], a.refs, 0)
    for run in a.runs:
        r = offsets(run, refs, a.samples)
        cm = {k: f"{100 * v:.1f}" for k, v in r.items()}
        print(
            f"{run}: distance {cm['distance']} cm, spread {cm['spread']} cm "
            f"({r['spread'] / r['distance']:.2f} x), offset of the mean of {a.samples} {cm['offset']} cm "
            f"(hands {cm['offset_hands']}, arms {cm['offset_arms']}, legs {cm['offset_legs']}, "
            f"spine {cm['offset_spine']}) over {len(refs)} test references"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
