"""The sample corpus's OptiTrack files: the first motion of each action as a Motive skeleton
CSV export (Global space, Y up) in varied units, header layouts and rotation types, read by
`animgan.adapters.optitrack`."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.core import skeleton as sk
from animgan.core.files import atomic_write_text
from animgan.ops import kinematics
from animgan.pipeline.samples.labels import write_labels

MOTIVE_NAMES = {
    "Hips": "Hip",
    "Spine": "Ab",
    "Chest": "Chest",
    "Neck": "Neck",
    "Head": "Head",
    "LeftShoulder": "LShoulder",
    "LeftArm": "LUArm",
    "LeftForeArm": "LFArm",
    "LeftHand": "LHand",
    "RightShoulder": "RShoulder",
    "RightArm": "RUArm",
    "RightForeArm": "RFArm",
    "RightHand": "RHand",
    "LeftUpLeg": "LThigh",
    "LeftLeg": "LShin",
    "LeftFoot": "LFoot",
    "LeftToeBase": "LToe",
    "RightUpLeg": "RThigh",
    "RightLeg": "RShin",
    "RightFoot": "RFoot",
    "RightToeBase": "RToe",
}
SAMPLE_TAKE = "_00"  # one motion per action: keeps the corpus small


def format_motive(
    motion,
    units: str = "Millimeters",
    with_parent: bool = True,
    skeleton: str = "Skel",
    rotation_type: str = "Quaternion",
) -> str:
    """A Motive skeleton export of a canonical motion (Y up, Global space)."""
    s = {"Millimeters": 1000.0, "Meters": 1.0, "Centimeters": 100.0}[units]
    pos = motion.joint_positions() * s
    g = kinematics.global_rotations(motion.rotations)
    T = len(pos)
    rot = Rotation.from_matrix(g.reshape(-1, 3, 3))
    if rotation_type == "Quaternion":
        r = rot.as_quat().reshape(T, sk.N_JOINTS, 4)  # x, y, z, w
        r_axes = ["X", "Y", "Z", "W"]
    else:
        r = rot.as_euler(rotation_type, degrees=True).reshape(T, sk.N_JOINTS, 3)
        r_axes = ["X", "Y", "Z"]
    n = len(motion.times)
    head = [
        "Format Version",
        "1.25" if with_parent else "1.23",
        "Take Name",
        motion.name,
        "Take Notes",
        "",
        "Capture Frame Rate",
        f"{motion.fps:g}",
        "Export Frame Rate",
        f"{motion.fps:g}",
        "Capture Start Time",
        "2024-01-01 00.00.00.000 AM",
        "Capture Start Frame",
        "0",
        "Total Frames in Take",
        str(n),
        "Total Exported Frames",
        str(n),
        "Rotation Type",
        rotation_type,
        "Length Units",
        units,
        "Coordinate Space",
        "Global",
    ]
    types, names, ids, parents, kinds = ["", "Type"], ["", "Name"], ["", "ID"], ["", "Parent"], ["", ""]
    axes = ["Frame", "Time (Seconds)"]
    cols = [np.arange(n, dtype=float)[:, None], motion.times[:, None]]
    for j, joint in enumerate(sk.JOINTS):
        name = f"{skeleton}:{MOTIVE_NAMES[joint]}"
        par = "Root" if sk.PARENTS[j] < 0 else f"{skeleton}:{MOTIVE_NAMES[sk.JOINTS[sk.PARENTS[j]]]}"
        for kind, ax, block in (("Rotation", r_axes, r[:, j]), ("Position", ["X", "Y", "Z"], pos[:, j])):
            for a in ax:
                types.append("Bone")
                names.append(name)
                ids.append(str(j + 1))
                parents.append(par)
                kinds.append(kind)
                axes.append(a)
            cols.append(block)
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(head)
    w.writerow([])
    for row in (types, names, ids) + ((parents,) if with_parent else ()) + (kinds, axes):
        w.writerow(row)
    table = np.concatenate(cols, axis=1)
    np.savetxt(out, table, fmt=["%d", "%.6f"] + ["%.6f"] * (table.shape[1] - 2), delimiter=",")
    return out.getvalue()


def write_sample(motion, folder: Path) -> list[Path]:
    """Sample-corpus writer: the first motion of each action as a Motive skeleton CSV (varied units/layout)."""
    if not motion.name.endswith(SAMPLE_TAKE):
        return []
    variant = sum(map(ord, motion.label)) % 3
    units, parent, rtype = (
        ("Millimeters", True, "Quaternion"),
        ("Meters", False, "Quaternion"),
        ("Centimeters", True, "XYZ"),
    )[variant]
    path = Path(folder) / f"{motion.name}_motive.csv"
    atomic_write_text(path, format_motive(motion, units=units, with_parent=parent, rotation_type=rtype))
    side = write_labels(path, motion, f"motive-{units.lower()}-{rtype.lower()}")
    return [path, side]
