"""The SMPL body: the joint template, user body models (joints regressed from betas), FK, body points.

Joint positions come from FK of the axis-angle rotations over a joint template: the mean-shape
SMPL template shipped as `smpl_template.json` (origin cited there), or a user's own SMPL / SMPL-H /
SMPL-X `.npz` (`v_template`, `shapedirs`, `J_regressor`, read without pickle) with the take's
`betas`, so each subject keeps their own proportions.  As SMPL does, the pelvis is the template's
pelvis plus `trans`, unrotated.  Read by `animgan.adapters.smpl` (AMASS and video-mocap files).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.adapters.base import AdapterError
from animgan.ops.retarget import CHEST_FRACTION, SPINE_FRACTION, along_chain

_TEMPLATE = json.loads((Path(__file__).with_name("smpl_template.json")).read_text())
JOINTS: tuple[str, ...] = tuple(_TEMPLATE["joints"])
PARENTS: tuple[int, ...] = tuple(_TEMPLATE["parents"])
MEAN_REST = np.asarray(_TEMPLATE["rest_m"], dtype=np.float64)  # (24, 3), Y up
J = {n: i for i, n in enumerate(JOINTS)}
BODY_JOINTS = 22  # pelvis .. right_wrist: what every SMPL family member shares
# canonical body point <- SMPL joint (SMPL's "foot" is the ball of the foot; its "hand" the
# middle of the palm), Spine/Chest along the spine chain; the rest from the joints' rotations
POINT_JOINTS = {
    "Hips": "pelvis",
    "Neck": "neck",
    "Head": "head",
    "LeftShoulder": "left_collar",
    "LeftArm": "left_shoulder",
    "LeftForeArm": "left_elbow",
    "LeftHand": "left_wrist",
    "LeftHandEnd": "left_hand",
    "RightShoulder": "right_collar",
    "RightArm": "right_shoulder",
    "RightForeArm": "right_elbow",
    "RightHand": "right_wrist",
    "RightHandEnd": "right_hand",
    "LeftUpLeg": "left_hip",
    "LeftLeg": "left_knee",
    "LeftFoot": "left_ankle",
    "LeftToeBase": "left_foot",
    "RightUpLeg": "right_hip",
    "RightLeg": "right_knee",
    "RightFoot": "right_ankle",
    "RightToeBase": "right_foot",
}
SPINE_CHAIN = ("pelvis", "spine1", "spine2", "spine3", "neck")
# points off a joint along a rest-pose direction, carried by that joint's rotation (metres)
MARKERS = {
    "HeadTop": ("head", (0.0, 0.15, 0.0)),
    "HeadFront": ("head", (0.0, 0.0, 0.10)),
    "LeftHandUp": ("left_wrist", (0.0, 0.05, 0.0)),
    "RightHandUp": ("right_wrist", (0.0, 0.05, 0.0)),
    "LeftToeEnd": ("left_foot", (0.0, 0.0, 0.05)),
    "RightToeEnd": ("right_foot", (0.0, 0.0, 0.05)),
}


def forward_kinematics(rotvec: np.ndarray, trans: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SMPL FK: (T, 24, 3) axis-angle local rotations, (T, 3) translation, (24, 3) rest joints ->
    world joint positions (T, 24, 3) and world rotations (T, 24, 3, 3).  Vectorised over frames."""
    T = len(rotvec)
    local = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(T, len(PARENTS), 3, 3)
    world = np.empty_like(local)
    pos = np.empty((T, len(PARENTS), 3))
    for j, p in enumerate(PARENTS):  # 24 joints, every frame at once
        if p < 0:
            world[:, j] = local[:, j]
            pos[:, j] = rest[j] + trans  # the pelvis plus trans, unrotated (as SMPL does)
        else:
            world[:, j] = world[:, p] @ local[:, j]
            pos[:, j] = pos[:, p] + world[:, p] @ (rest[j] - rest[p])
    return pos, world


def load_body_model(path: str | Path) -> dict[str, np.ndarray]:
    """A user's SMPL / SMPL-H / SMPL-X model `.npz` (the official releases' keys), without pickle."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            model = {k: np.asarray(z[k], dtype=np.float64) for k in ("v_template", "shapedirs", "J_regressor")}
    except KeyError as e:
        raise AdapterError(path, f"body model has no {e.args[0]!r} array (expected SMPL-family .npz)") from None
    except ValueError as e:
        why = (
            "needs pickle (a .pkl model or a sparse regressor); convert it to plain arrays"
            if "allow_pickle" in str(e) or "Object arrays" in str(e)
            else str(e)
        )
        raise AdapterError(path, f"body model unreadable: {why}") from None
    except (OSError, zipfile.BadZipFile) as e:
        raise AdapterError(path, f"body model unreadable: {e}") from None
    v, sd, jr = model["v_template"], model["shapedirs"], model["J_regressor"]
    if (
        v.ndim != 2
        or v.shape[1] != 3
        or sd.shape[:2] != v.shape
        or jr.ndim != 2
        or jr.shape[1] != len(v)
        or jr.shape[0] < BODY_JOINTS
    ):
        raise AdapterError(
            path, f"body model arrays do not fit: v_template {v.shape}, shapedirs {sd.shape}, J_regressor {jr.shape}"
        )
    return model


def rest_joints(model: dict[str, np.ndarray] | None, betas: np.ndarray | None) -> np.ndarray:
    """The (24, 3) rest joints: the model's regressed joints for `betas` (body joints; the hand
    points placed as the template places them off the wrists), else the mean-shape template."""
    if model is None:
        return MEAN_REST.copy()
    b = np.zeros(model["shapedirs"].shape[2]) if betas is None else np.asarray(betas, dtype=np.float64).ravel()
    n = min(len(b), model["shapedirs"].shape[2])
    verts = model["v_template"] + model["shapedirs"][:, :, :n] @ b[:n]
    joints = model["J_regressor"] @ verts
    rest = MEAN_REST.copy()
    rest[:BODY_JOINTS] = joints[:BODY_JOINTS]
    for hand, wrist in ((J["left_hand"], J["left_wrist"]), (J["right_hand"], J["right_wrist"])):
        rest[hand] = rest[wrist] + MEAN_REST[hand] - MEAN_REST[wrist]
    return rest


def to_points(pos: np.ndarray, world: np.ndarray, up: np.ndarray) -> dict[str, np.ndarray]:
    """World joints and rotations (the file's frame) -> canonical body points, Y up."""
    pts = {bp: pos[:, J[j]] @ up.T for bp, j in POINT_JOINTS.items()}
    chain = [pos[:, J[j]] @ up.T for j in SPINE_CHAIN]
    pts["Spine"] = along_chain(chain, SPINE_FRACTION)
    pts["Chest"] = along_chain(chain, CHEST_FRACTION)
    for name, (joint, offset) in MARKERS.items():
        pts[name] = (pos[:, J[joint]] + world[:, J[joint]] @ np.asarray(offset)) @ up.T
    return pts
