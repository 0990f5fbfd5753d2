"""`animgan export-bvh`: write one clip of a build as a BVH file."""

from __future__ import annotations

import argparse
import sys

from animgan.commands import add_force, check_new_file


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out")
    p.add_argument("--id", required=True, help="seq_id of the clip")
    p.add_argument("-o", "--output", required=True, help="BVH file to write")
    add_force(p)


def run(a: argparse.Namespace) -> int:
    check_new_file(a.output, a.force)
    from animgan.formats import bvh as bvh_format
    from animgan.ops import canonical_bvh
    from animgan.schemas.lookup import clip_motion

    clip = clip_motion(a.out, a.id)
    if clip is None:
        print(f"no clip with seq_id {a.id!r} in {a.out}", file=sys.stderr)
        return 1
    bvh_format.write(a.output, canonical_bvh.clip_to_bvh(clip.rotations, clip.root_position, fps=clip.fps))
    print(f"wrote {a.output} ({clip.n_frames} frames)")
    return 0
