"""`animgan export-bvh`: write one clip of a build as a BVH file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out")
    p.add_argument("--id", required=True, help="seq_id of the clip")
    p.add_argument("-o", "--output", required=True, help="BVH file to write")


def run(a: argparse.Namespace) -> int:
    import pyarrow.compute as pc

    from animgan.formats import bvh as bvh_format
    from animgan.ops import canonical_bvh
    from animgan.schemas import manifest as mf
    from animgan.schemas.shards import frames_array

    t = mf.read_table(Path(a.out), columns=["seq_id", "rotations", "root_position", "fps"])
    hit = t.filter(pc.equal(t.column("seq_id"), a.id))
    if hit.num_rows == 0:
        print(f"no clip with seq_id {a.id!r} in {a.out}", file=sys.stderr)
        return 1
    rot = frames_array(hit.column("rotations"), 0, 84).reshape(-1, 21, 4)
    root = frames_array(hit.column("root_position"), 0, 3)
    bvh_format.write(a.output, canonical_bvh.clip_to_bvh(rot, root, fps=hit.column("fps")[0].as_py()))
    print(f"wrote {a.output} ({len(rot)} frames)")
    return 0
