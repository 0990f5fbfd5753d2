"""`animgan export-gltf`: write one clip of a build, or a clip `animgan generate` wrote as a
canonical BVH file, as a binary glTF 2.0 skeleton animation (.glb).

    animgan export-gltf OUT --id SEQ_ID -o clip.glb
    animgan export-gltf --bvh generated.bvh -o clip.glb
    animgan export-gltf OUT --id SEQ_ID -o clip.glb --fps 30     # resampled to 30 fps
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from animgan.commands import UsageError, add_force, check_new_file, existing_folder
from animgan.commands.export_bvh import add_fps, at_rate, check_fps


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", nargs="?", help="the built data set (with --id)")
    p.add_argument("--id", help="seq_id of the clip in OUT")
    p.add_argument("--bvh", help="a canonical animgan BVH file (what `animgan generate` writes) instead")
    p.add_argument("-o", "--output", required=True, help=".glb file to write")
    add_fps(p)
    add_force(p)


def _check(a: argparse.Namespace) -> None:
    if (a.id is None) == (a.bvh is None):
        raise UsageError("export-gltf: give exactly one of --id (with OUT) and --bvh")
    if a.id is not None and a.out is None:
        raise UsageError("export-gltf: --id needs the built data set OUT")
    if a.bvh is not None and a.out is not None:
        raise UsageError(f"export-gltf: --bvh reads no data set (drop {a.out!r})")


def run(a: argparse.Namespace) -> int:
    check_new_file(a.output, a.force)
    _check(a)
    if a.out is not None:
        existing_folder(a.out, "data set folder")
    check_fps(a.fps)
    import numpy as np

    from animgan.formats import bvh as bvh_format
    from animgan.formats import gltf
    from animgan.ops import canonical_bvh, canonical_gltf

    if a.id is not None:
        from animgan.schemas.lookup import clip_motion

        clip = clip_motion(a.out, a.id)
        if clip is None:
            print(f"no clip with seq_id {a.id!r} in {a.out}", file=sys.stderr)
            return 1
        rot, root, fps, name = clip.rotations, clip.root_position, clip.fps, clip.seq_id
    else:
        src = Path(a.bvh)
        try:
            parsed = bvh_format.parse(src.read_text(encoding="utf-8", errors="replace"))
            rot, root = canonical_bvh.bvh_to_canonical(parsed)
        except OSError as e:
            print(f"{src}: {e.strerror or e}", file=sys.stderr)
            return 1
        except bvh_format.BvhFormatError as e:
            print(f"{src}: {e}", file=sys.stderr)
            return 1
        if not (parsed.frame_time > 0 and np.isfinite(parsed.frame_time)):
            print(f"{src}: Frame Time {parsed.frame_time}: not a rate", file=sys.stderr)
            return 1
        fps, name = 1.0 / parsed.frame_time, src.stem
    rot, root, fps = at_rate(rot, root, fps, a.fps)
    gltf.write(a.output, canonical_gltf.clip_to_gltf(rot, root, fps=fps, name=name))
    print(f"wrote {a.output} ({len(rot)} frames at {fps:g} fps)")
    return 0
