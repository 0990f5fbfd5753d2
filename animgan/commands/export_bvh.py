"""`animgan export-bvh`: write one clip of a build as a BVH file."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from animgan.commands import UsageError, add_force, check_new_file, existing_folder

if TYPE_CHECKING:  # the work imports numpy in run: `--help` loads nothing heavy
    import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out")
    p.add_argument("--id", required=True, help="seq_id of the clip")
    p.add_argument("-o", "--output", required=True, help="BVH file to write")
    add_fps(p)
    add_force(p)


def add_fps(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--fps",
        type=float,
        help="frame rate to write, e.g. 30 to scrub in Blender: the clip is resampled over the same "
        "duration (slerp, cubic-spline root); default: the clip's own rate",
    )


def check_fps(fps: float | None) -> None:
    """A rate the readers would take back (core.limits), else UsageError: `--fps 1e9` would
    interpolate millions of frames."""
    from animgan.core import limits

    why = None if fps is None else limits.rate_problem(fps, "--fps")
    if why:
        raise UsageError(why)


def at_rate(
    rot: np.ndarray, root: np.ndarray, fps: float, fps_out: float | None
) -> tuple[np.ndarray, np.ndarray, float]:
    """The clip at `fps_out` (unchanged when None or its own rate): (rotations, root, rate)."""
    if fps_out is None or fps_out == fps:
        return rot, root, fps
    from animgan.ops.retime import retime_clip

    return (*retime_clip(rot, root, fps, fps_out), fps_out)


def run(a: argparse.Namespace) -> int:
    existing_folder(a.out, "data set folder")
    check_new_file(a.output, a.force)
    check_fps(a.fps)
    from animgan.formats import bvh as bvh_format
    from animgan.ops import canonical_bvh
    from animgan.schemas.lookup import clip_motion

    clip = clip_motion(a.out, a.id)
    if clip is None:
        print(f"no clip with seq_id {a.id!r} in {a.out}", file=sys.stderr)
        return 1
    rot, root, fps = at_rate(clip.rotations, clip.root_position, clip.fps, a.fps)
    bvh_format.write(a.output, canonical_bvh.clip_to_bvh(rot, root, fps=fps))
    print(f"wrote {a.output} ({len(rot)} frames at {fps:g} fps)")
    return 0
