"""`animgan generate`: generate clips (BVH + preview) with a trained run."""

from __future__ import annotations

import argparse
import json

from animgan.commands import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder written by animgan train")
    p.add_argument("--reference", help="seq_id in the run's data set, or a BVH file")
    p.add_argument("-n", type=int, default=5, help="clips to generate")
    p.add_argument("-o", "--out", required=True, help="output folder for BVH files and the preview")
    p.add_argument(
        "--label", help="C-GAN condition (a value of the label field it was trained on); default: the reference's"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, help="length without a reference (C-GAN)")
    p.add_argument("--checkpoint", help="a checkpoint other than RUN/last.pt")
    p.add_argument("--no-preview", action="store_true")
    p.add_argument(
        "--no-foot-cleanup",
        action="store_true",
        help="leave the generator's feet as they are (default: plant them where they touch the ground)",
    )
    p.add_argument(
        "--rig",
        help="write onto this humanoid BVH's rig (Mixamo, CMU, ...): hierarchy, rest pose, "
        "channel orders; default: the canonical skeleton",
    )


def run(a: argparse.Namespace) -> int:
    from animgan.model.generate import GenerationError, generate

    try:
        s = generate(
            a.run,
            a.reference,
            a.n,
            a.out,
            label=a.label,
            seed=a.seed,
            preview=not a.no_preview,
            frames=a.frames,
            checkpoint=a.checkpoint,
            rig=a.rig,
            foot_cleanup=not a.no_foot_cleanup,
        )
    except GenerationError as e:
        raise UsageError(f"generate: {e}") from None
    print(json.dumps(s, indent=2))
    return 0
