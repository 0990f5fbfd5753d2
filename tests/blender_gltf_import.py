"""Run inside Blender: import one .glb with Blender's own glTF importer, write the world position of
every pose bone per frame.

    blender -b --factory-startup --python tests/blender_gltf_import.py -- IN.glb OUT.json
            --fps 5 [--meta META.json]

OUT.json is {bone_name: [[x, y, z] per frame]}: `armature.matrix_world @ pose_bone.head` after
`scene.frame_set`, in Blender's Z-up axes (the importer turns glTF's Y-up (x, y, z) into Blender's
(x, -z, y) itself).  META.json records what the import made and the frame mapping.

Import settings, and why (Blender 3.4 `io_scene_gltf2`):
- the importer keys a glTF time t at Blender frame t * scene.render.fps, so the scene's rate is set
  to the file's (an integer: --fps) before the import: file frame i is keyed at Blender frame i
  exactly and no F-curve interpolation is involved;
- the importer imports numpy, which Debian's blender does not depend on: without Debian's
  python3-numpy (.ci/run installs it) the script exits with NO_NUMPY and the test skips;
- bone_heuristic and guess_original_bind_pose keep their defaults: the first only turns the edit
  bones (the pose is corrected for it, heads do not move), the second reads the rest pose back from
  the inverse bind matrices, the same pose as the nodes' own.
"""

from __future__ import annotations

import argparse
import json
import sys

import bpy

NO_NUMPY = 3  # exit status: the test skips


def _args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="blender_gltf_import.py")
    p.add_argument("glb")
    p.add_argument("out")
    p.add_argument("--fps", type=int, required=True, help="the file's frame rate (an integer)")
    p.add_argument("--meta")
    return p.parse_args(argv)


def main(argv: list[str]) -> None:
    a = _args(argv)
    try:
        import numpy  # noqa: F401
    except ImportError:
        print("Blender's Python has no numpy (its glTF importer needs it): apt-get install python3-numpy")
        sys.exit(NO_NUMPY)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = a.fps, 1.0
    before = set(bpy.data.objects)
    result = bpy.ops.import_scene.gltf(filepath=a.glb)
    if result != {"FINISHED"}:
        raise SystemExit(f"import failed: {result}")
    new = [o for o in bpy.data.objects if o not in before]
    arms = [o for o in new if o.type == "ARMATURE"]
    if len(arms) != 1:
        raise SystemExit(f"expected one armature, the import made {[(o.name, o.type) for o in new]}")
    arm = arms[0]
    action = arm.animation_data.action if arm.animation_data else None
    if action is None:
        raise SystemExit("the armature has no action")
    first, last = (int(round(x)) for x in action.frame_range)
    heads: dict[str, list] = {pb.name: [] for pb in arm.pose.bones}
    for f in range(first, last + 1):
        scene.frame_set(f)
        mw = arm.matrix_world
        for pb in arm.pose.bones:
            heads[pb.name].append(list(mw @ pb.head))
    with open(a.out, "w") as fh:
        json.dump(heads, fh)
    if a.meta:
        meta = {
            "objects": sorted((o.name, o.type) for o in new),
            "armature": arm.name,
            "frames": [first, last],
            "keyframes_per_fcurve": sorted({len(c.keyframe_points) for c in action.fcurves}),
            "keyed_frames": sorted({round(k.co[0], 6) for c in action.fcurves for k in c.keyframe_points}),
            "parents": {b.name: b.parent.name if b.parent else None for b in arm.data.bones},
            "matrix_world": [list(r) for r in arm.matrix_world],
            "scene_fps": scene.render.fps / scene.render.fps_base,
            "blender_version": bpy.app.version_string,
        }
        with open(a.meta, "w") as fh:
            json.dump(meta, fh)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else [])
