"""The sample corpus's BVH files: each motion on one of the `SAMPLE_RIGS`, rig variants whose
names, channel orders, units and up axes the BVH adapter must detect (`rig_bvh`; tests also use
them as templates)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.core import skeleton as sk
from animgan.core.units import RIG_UNITS
from animgan.formats.bvh import Bvh, write
from animgan.ops.canonical_bvh import canonical_hierarchy
from animgan.pipeline.samples.labels import write_labels

# Rig variants the sample corpus writes, so the build meets names, orders, units and axes it must
# detect: (name style, Euler order, unit, up axis, translation channels on every joint).
SAMPLE_RIGS = {
    "canonical": (None, "ZXY", "m", "y", False),
    "cmu": ({"Chest": "Spine1", "Spine": "LowerBack", "LeftShoulder": "LeftShoulder"}, "ZYX", "cmu", "y", False),
    "mixamo": ("mixamorig:", "XYZ", "cm", "y", False),
    "bandai": (
        {
            "LeftShoulder": "Shoulder_L",
            "LeftArm": "UpperArm_L",
            "LeftForeArm": "LowerArm_L",
            "LeftHand": "Hand_L",
            "LeftUpLeg": "UpperLeg_L",
            "LeftLeg": "LowerLeg_L",
            "LeftFoot": "Foot_L",
            "LeftToeBase": "Toes_L",
        },
        "YXZ",
        "cm",
        "z",
        True,
    ),
}


def _rename(name: str, style) -> str:
    if style is None:
        return name
    if isinstance(style, str):
        return style + name
    if name in style:
        return style[name]
    if name.startswith("Right"):
        left = "Left" + name[5:]
        if left in style:
            return style[left].replace("_L", "_R") if style[left].endswith("_L") else "Right" + style[left][4:]
    return name


def rig_bvh(rotations: np.ndarray, root_position: np.ndarray, fps: float, rig: str) -> Bvh:
    """A canonical motion written on one of the SAMPLE_RIGS (same geometry, other conventions)."""
    style, order, unit, up, all_pos = SAMPLE_RIGS[rig]
    names, parents, offsets, is_end = canonical_hierarchy()
    s = 1.0 / RIG_UNITS[unit]
    C = np.eye(3) if up == "y" else Rotation.from_euler("x", 90, degrees=True).as_matrix()  # Y-up -> Z-up
    joint_nodes = [i for i, e in enumerate(is_end) if not e]
    order_j = [sk.INDEX[names[i]] for i in joint_nodes]
    m = Rotation.from_quat(
        np.asarray(rotations, dtype=np.float64)[:, order_j].reshape(-1, 4), scalar_first=True
    ).as_matrix()
    m = C @ m @ C.T  # the same pose seen in the rig's axes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        eul = Rotation.from_matrix(m).as_euler(order, degrees=True).reshape(len(rotations), len(joint_nodes), 3)
    offs = (offsets @ C.T) * s
    offs[0] = 0.0
    root = (np.asarray(root_position, dtype=np.float64) @ C.T) * s
    cols: list[np.ndarray] = []
    channels: list[list[str]] = []
    rot_names = [f"{a.lower()}rotation" for a in order]
    k = 0
    for i, (p, e) in enumerate(zip(parents, is_end)):
        if e:
            channels.append([])
            continue
        if p < 0 or all_pos:
            channels.append(["xposition", "yposition", "zposition"] + rot_names)
            cols.append(root if p < 0 else np.broadcast_to(offs[i], root.shape))
        else:
            channels.append(rot_names)
        cols.append(eul[:, k])
        k += 1
    return Bvh(
        [_rename(n, style) if not e else n for n, e in zip(names, is_end)],
        parents,
        offs,
        channels,
        is_end,
        1.0 / fps,
        np.concatenate(cols, axis=1),
    )


def write_sample(motion, folder: Path) -> list[Path]:
    """Sample-corpus writer: each motion on one rig variant, cycling through SAMPLE_RIGS."""
    rigs = list(SAMPLE_RIGS)
    rig = rigs[sum(map(ord, motion.name)) % len(rigs)]
    path = Path(folder) / f"{motion.name}.bvh"
    write(path, rig_bvh(motion.rotations, motion.root_position, motion.fps, rig))
    sidecar = write_labels(path, motion, rig)
    return [path, sidecar]
