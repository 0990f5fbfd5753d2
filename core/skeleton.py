"""The canonical 21-joint skeleton: the contract between adapters, shards, trainer and exported BVH.

Y up, metres, rest pose a T-pose facing +Z (so the character's left is +X).  Every clip uses the
same bone lengths: Winter's segment proportions for a 1.75 m adult (D. A. Winter, *Biomechanics
and Motor Control of Human Movement*, 4th ed., 2009, fig. 4.1: segment lengths as fractions of
body height H).  Spine and neck proportions follow the MMM reference model, which is built on the
same anthropometric table (hip joint 0.530 H, shoulder 0.818 H, chin 0.870 H).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HEIGHT_M = 1.75

JOINTS: tuple[str, ...] = (
    "Hips",
    "Spine",
    "Chest",
    "Neck",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "LeftToeBase",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "RightToeBase",
)
PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 3, 2, 5, 6, 7, 2, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19)
N_JOINTS = len(JOINTS)
INDEX = {name: i for i, name in enumerate(JOINTS)}

# Winter (2009) fractions of H.
_H = HEIGHT_M
_W = {
    "hip_height": 0.530,
    "thigh": 0.245,
    "shank": 0.246,
    "ankle_height": 0.039,
    "foot": 0.152,
    "upper_arm": 0.186,
    "forearm": 0.146,
    "hand": 0.108,
    "shoulder_height": 0.818,
    "shoulder_halfwidth": 0.1295,
    "hip_halfwidth": 0.052,
    "chin_height": 0.870,
}


def _offsets() -> np.ndarray:
    """Rest-pose offset of every joint from its parent (metres)."""
    w = {k: v * _H for k, v in _W.items()}
    torso = w["shoulder_height"] - w["hip_height"]  # 0.288 H: hips -> neck base
    spine, chest, neck = 0.25 * torso, 0.35 * torso, 0.40 * torso
    clav_x, clav_drop = 0.020 * _H, 0.020 * _H  # sternoclavicular joint: just below the neck base
    off = {
        "Hips": (0.0, w["hip_height"], 0.0),
        "Spine": (0.0, spine, 0.0),
        "Chest": (0.0, chest, 0.0),
        "Neck": (0.0, neck, 0.0),
        "Head": (0.0, w["chin_height"] - w["shoulder_height"], 0.0),
        "LeftShoulder": (clav_x, neck - clav_drop, 0.0),
        "LeftArm": (w["shoulder_halfwidth"] - clav_x, clav_drop, 0.0),  # shoulder joint at 0.818 H
        "LeftForeArm": (w["upper_arm"], 0.0, 0.0),
        "LeftHand": (w["forearm"], 0.0, 0.0),
        "LeftUpLeg": (w["hip_halfwidth"], 0.0, 0.0),
        "LeftLeg": (0.0, -w["thigh"], 0.0),
        "LeftFoot": (0.0, -w["shank"], 0.0),
        "LeftToeBase": (0.0, -w["ankle_height"], 0.70 * w["foot"]),
    }
    out = np.zeros((N_JOINTS, 3))
    for name, v in off.items():
        out[INDEX[name]] = v
        if name.startswith("Left"):
            mirror = "Right" + name[4:]
            out[INDEX[mirror]] = (-v[0], v[1], v[2])
    return out


OFFSETS: np.ndarray = _offsets()
OFFSETS.setflags(write=False)

# End Sites: after Head, the hands and the toes (offset in the joint's own rest frame).
END_SITES: dict[int, np.ndarray] = {
    INDEX["Head"]: np.array([0.0, (1.0 - _W["chin_height"]) * _H, 0.0]),
    INDEX["LeftHand"]: np.array([_W["hand"] * _H, 0.0, 0.0]),
    INDEX["RightHand"]: np.array([-_W["hand"] * _H, 0.0, 0.0]),
    INDEX["LeftToeBase"]: np.array([0.0, 0.0, 0.30 * _W["foot"] * _H]),
    INDEX["RightToeBase"]: np.array([0.0, 0.0, 0.30 * _W["foot"] * _H]),
}
# The body point (animgan.core.motion) at each end site, by the joint that carries it.
END_SITE_NAMES: dict[str, str] = {
    "Head": "HeadTop",
    "LeftHand": "LeftHandEnd",
    "RightHand": "RightHandEnd",
    "LeftToeBase": "LeftToeEnd",
    "RightToeBase": "RightToeEnd",
}

# Left/right pairs (for mirroring) and the body halves (for crossover).
MIRROR: tuple[int, ...] = tuple(
    INDEX["Right" + n[4:]] if n.startswith("Left") else INDEX["Left" + n[5:]] if n.startswith("Right") else i
    for i, n in enumerate(JOINTS)
)
LOWER_BODY: tuple[int, ...] = (0,) + tuple(range(13, 21))
UPPER_BODY: tuple[int, ...] = tuple(range(1, 13))
FOOT_JOINTS: tuple[int, ...] = (INDEX["LeftFoot"], INDEX["LeftToeBase"], INDEX["RightFoot"], INDEX["RightToeBase"])


def children(j: int) -> list[int]:
    return [c for c, p in enumerate(PARENTS) if p == j]


def rest_positions() -> np.ndarray:
    """World positions of the joints in the rest pose (21 x 3)."""
    pos = np.zeros((N_JOINTS, 3))
    for j, p in enumerate(PARENTS):
        pos[j] = OFFSETS[j] if p < 0 else pos[p] + OFFSETS[j]
    return pos


def bone_lengths() -> np.ndarray:
    """Length of the bone ending at each joint (0 for the root)."""
    out = np.linalg.norm(OFFSETS, axis=1)
    out[0] = 0.0
    return out


def describe(fps: float = 5.0) -> dict:
    """The skeleton and the conventions of the data, as plain JSON-able values: what a reader
    without animgan needs to do FK with numpy alone (it travels in every shard's schema metadata
    and in the manifest)."""
    return {
        "joints": list(JOINTS),
        "parents": list(PARENTS),
        "offsets_m": [[round(float(x), 6) for x in row] for row in OFFSETS],
        "end_sites_m": {JOINTS[j]: [round(float(x), 6) for x in v] for j, v in END_SITES.items()},
        "rotations": "local unit quaternions (w, x, y, z) per joint, rotating the joint's frame relative "
        "to its parent's; world rotation G_j = G_parent(j) @ R_j",
        "fk": "p_root = root_position; p_j = p_parent(j) + G_parent(j) @ offsets_m[j]; an end site "
        "of joint j is p_j + G_j @ end_sites_m[j]",
        "axes": "right-handed, Y up; the rest pose is a T-pose facing +Z, the character's left is +X",
        "units": "metres",
        "rest_pose": "all rotations identity",
        "fps": float(fps),
        "height_m": HEIGHT_M,
    }


@dataclass(frozen=True)
class Bone:
    parent: str
    child: str


# The bones whose directions the retargeting check measures (issue 2).
LIMB_BONES: tuple[Bone, ...] = tuple(
    Bone(side + a, side + b)
    for side in ("Left", "Right")
    for a, b in (("Arm", "ForeArm"), ("ForeArm", "Hand"), ("UpLeg", "Leg"), ("Leg", "Foot"))
)
