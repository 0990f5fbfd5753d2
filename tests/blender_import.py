"""Run inside Blender: import one BVH, write the world position of every pose bone per frame.

    blender -b --factory-startup --python tests/blender_import.py -- IN.bvh OUT.json
            [--tails TAILS.json] [--meta META.json] [--frames 0,1,5]

OUT.json is {bone_name: [[x, y, z] per frame]}: `armature.matrix_world @ pose_bone.head` after
`scene.frame_set`, in Blender's Z-up axes.  TAILS.json is the same for `pose_bone.tail` (where
an End Site bone ends).  META.json records the frame mapping and settings the import used.

Import settings, and why (Blender 3.4 `io_anim_bvh`):
- axis_forward='-Z', axis_up='Y' (the importer defaults, for a Y-up file): the armature is
  rotated so file (x, y, z) lands at Blender (x, -z, y), then `transform_apply` bakes that in.
- frame_start=1, use_fps_scale=False: file frame i is keyed at Blender frame 1 + i exactly (the
  importer's internal "skip_frame" only drops the rest-pose entry it prepends itself), so no
  F-curve interpolation is involved.
- update_scene_fps/update_scene_duration=True: the scene runs at the file's rate and is long
  enough; neither changes the frame mapping once use_fps_scale is off.
- rotate_mode='NATIVE': each bone keeps the file's Euler order.
"""

from __future__ import annotations

import argparse
import builtins
import json
import sys

import bpy
from io_anim_bvh import import_bvh

FRAME_START = 1


def _open_without_u(file, mode="r", *args, **kwargs):
    """Blender 3.4's importer opens with mode 'rU', which Python 3.11 rejects."""
    return builtins.open(file, mode.replace("U", ""), *args, **kwargs)


def _file_frames(path: str) -> int:
    """The 'Frames:' count from the file header (independent of what Blender imported)."""
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            parts = line.split()
            if len(parts) == 2 and parts[0].lower() == "frames:":
                return int(parts[1])
    raise SystemExit(f"{path}: no 'Frames:' line")


def _args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="blender_import.py")
    p.add_argument("bvh")
    p.add_argument("out")
    p.add_argument("--tails")
    p.add_argument("--meta")
    p.add_argument("--frames", help="comma-separated file frame indices (default: all)")
    return p.parse_args(argv)


def main(argv: list[str]) -> None:
    a = _args(argv)
    import_bvh.open = _open_without_u  # module global shadows the builtin inside the importer
    before = set(bpy.data.objects)
    result = bpy.ops.import_anim.bvh(
        filepath=a.bvh,
        axis_forward="-Z",
        axis_up="Y",
        global_scale=1.0,
        rotate_mode="NATIVE",
        frame_start=FRAME_START,
        use_fps_scale=False,
        update_scene_fps=True,
        update_scene_duration=True,
        use_cyclic=False,
    )
    if result != {"FINISHED"}:
        raise SystemExit(f"import failed: {result}")
    arm = next(o for o in bpy.data.objects if o not in before and o.type == "ARMATURE")
    n = _file_frames(a.bvh)
    frames = [int(f) for f in a.frames.split(",")] if a.frames else list(range(n))
    scene = bpy.context.scene
    heads: dict[str, list] = {pb.name: [] for pb in arm.pose.bones}
    tails: dict[str, list] = {pb.name: [] for pb in arm.pose.bones}
    for i in frames:
        scene.frame_set(FRAME_START + i)
        mw = arm.matrix_world
        for pb in arm.pose.bones:
            heads[pb.name].append(list(mw @ pb.head))
            tails[pb.name].append(list(mw @ pb.tail))
    with open(a.out, "w") as f:
        json.dump(heads, f)
    if a.tails:
        with open(a.tails, "w") as f:
            json.dump(tails, f)
    if a.meta:
        action = arm.animation_data.action
        meta = {
            "file_frames": n,
            "frames": frames,
            "blender_frames": [FRAME_START + i for i in frames],
            "action_frame_range": list(action.frame_range),
            "keyframes_per_fcurve": sorted({len(c.keyframe_points) for c in action.fcurves}),
            "rotation_modes": {pb.name: pb.rotation_mode for pb in arm.pose.bones},
            "parents": {b.name: b.parent.name if b.parent else None for b in arm.data.bones},
            "matrix_world": [list(r) for r in arm.matrix_world],
            "scene_fps": scene.render.fps / scene.render.fps_base,
            # the importer sets fps = round(1 / Frame Time) and fps_base to make up the rest
            "render_fps": scene.render.fps,
            "fps_base": scene.render.fps_base,
            "scene_frame_end": scene.frame_end,
            "blender_version": bpy.app.version_string,
        }
        with open(a.meta, "w") as f:
            json.dump(meta, f)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else [])
