"""The sample corpus's joint CSVs: the third motion of each action as a lab-named joint-position
CSV with its `.mapping.json`, in alternating units, up axes, frame/time columns and coordinate
spellings, read by `animgan.adapters.joint_csv`."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np

from animgan.adapters import markersets as ms
from animgan.adapters.joint_csv import MARKER
from animgan.core.files import atomic_write_text
from animgan.core.units import LENGTH_UNITS
from animgan.ops import retarget
from animgan.pipeline.samples.labels import write_labels

SAMPLE_TAKE = "_02"
# A lab-style naming the mapping has to translate.
SAMPLE_NAMES = {
    "Hips": "pelvis",
    "Spine": "spine_low",
    "Chest": "spine_high",
    "Neck": "neck_base",
    "Head": "head",
    "HeadTop": "head_top",
    "LeftShoulder": "l_clavicle",
    "LeftArm": "l_shoulder",
    "LeftForeArm": "l_elbow",
    "LeftHand": "l_wrist",
    "LeftHandEnd": "l_fingertip",
    "LeftUpLeg": "l_hip",
    "LeftLeg": "l_knee",
    "LeftFoot": "l_ankle",
    "LeftToeBase": "l_ball",
    "LeftToeEnd": "l_toetip",
}
for _k, _v in list(SAMPLE_NAMES.items()):
    if _k.startswith("Left"):
        SAMPLE_NAMES["Right" + _k[4:]] = "r_" + _v[2:]


def format_joint_csv(
    motion, names: dict[str, str], scale: float, up: str, marker: bool, time_column: bool, spelling: str = "{}_{}"
) -> str:
    """Joint positions of a SampleMotion as a joint CSV (file units and axes)."""
    pts = motion.points()
    to_file = ms.up_rotation(up).T  # Y up -> the file's up axis
    order = [bp for bp in retarget.BODY_POINTS if bp in pts and bp in names]
    cols = [np.asarray(pts[bp]) @ to_file.T * scale for bp in order]
    T = len(motion.times)
    first = [motion.times[:, None]] if time_column else [np.arange(T, dtype=float)[:, None]]
    header = ["time" if time_column else "frame"] + [spelling.format(names[bp], a) for bp in order for a in "xyz"]
    out = io.StringIO()
    if marker:
        out.write(MARKER + "\n")
    out.write(",".join(header) + "\n")
    table = np.concatenate(first + cols, axis=1)
    np.savetxt(out, table, fmt=["%.6f" if time_column else "%d"] + ["%.5f"] * (table.shape[1] - 1), delimiter=",")
    return out.getvalue()


def write_sample(motion, folder: Path) -> list[Path]:
    """Sample-corpus writer: the third motion of each action as a joint CSV with a mapping.

    Variants alternate: mm / Z up / frame column + fps in the mapping + `_x` spelling and the
    marker line, or cm / Y up / time column / `.X` spelling, found through the mapping alone."""
    if not motion.name.endswith(SAMPLE_TAKE):
        return []
    v = sum(map(ord, motion.label)) % 2
    units, up, marker, tcol, spell = (("mm", "z", True, False, "{}_{}"), ("cm", "y", False, True, "{}.{}"))[v]
    scale = 1.0 / LENGTH_UNITS[units]
    path = Path(folder) / f"{motion.name}_joints.csv"
    text = format_joint_csv(motion, SAMPLE_NAMES, scale, up, marker, tcol, spell)
    if v == 1:  # upper-case axis letters, as many tools write them
        first, _, rest = text.partition("\n")
        text = re.sub(r"\.([xyz])(?=,|$)", lambda m: "." + m.group(1).upper(), first) + "\n" + rest
    atomic_write_text(path, text)
    mapping = {"units": units, "up": up, "joints": SAMPLE_NAMES}
    if not tcol:
        mapping["fps"] = motion.fps
    mp = path.with_suffix(".mapping.json")
    atomic_write_text(mp, json.dumps(mapping, indent=1))
    side = write_labels(path, motion, f"joint-csv-{units}-{up}up")
    return [path, mp, side]
