"""The sample corpus's SMPL files: the first motion of each action as an AMASS take (SMPL-H
layout, Z up) on the mean template of `animgan.adapters.smpl_body`, with its subject's `shape.npz`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.adapters.smpl import Z_UP_TO_Y_UP
from animgan.adapters.smpl_body import BODY_JOINTS, JOINTS, MEAN_REST, PARENTS, POINT_JOINTS, J
from animgan.core.files import atomic_open
from animgan.pipeline.samples.labels import write_labels

SAMPLE_TAKE = "_00"
# SMPL joint <- the canonical joint whose world rotation it takes, and the canonical bone
# (joint -> child) its own rest bone is turned onto (limbs only: the torso's rest curve is kept)
_DRIVEN_BY = {
    "pelvis": "Hips",
    "spine1": "Spine",
    "spine2": "Chest",
    "spine3": "Chest",
    "neck": "Neck",
    "head": "Head",
    "left_collar": "LeftShoulder",
    "right_collar": "RightShoulder",
    "left_hip": "LeftUpLeg",
    "right_hip": "RightUpLeg",
    "left_knee": "LeftLeg",
    "right_knee": "RightLeg",
    "left_ankle": "LeftFoot",
    "right_ankle": "RightFoot",
    "left_foot": "LeftToeBase",
    "right_foot": "RightToeBase",
    "left_shoulder": "LeftArm",
    "right_shoulder": "RightArm",
    "left_elbow": "LeftForeArm",
    "right_elbow": "RightForeArm",
    "left_wrist": "LeftHand",
    "right_wrist": "RightHand",
    "left_hand": "LeftHand",
    "right_hand": "RightHand",
}
# SMPL joint -> (its child, the canonical point its bone is turned onto): every bone whose
# child the reader uses, so the read-back points lie along the canonical bones
_BONE_ONTO = {
    "pelvis": ("spine1", "Spine"),
    "spine1": ("spine2", "Chest"),
    "spine2": ("spine3", "Neck"),
    "spine3": ("neck", "Neck"),
    "neck": ("head", "Head"),
    "left_hip": ("left_knee", "LeftLeg"),
    "right_hip": ("right_knee", "RightLeg"),
    "left_knee": ("left_ankle", "LeftFoot"),
    "right_knee": ("right_ankle", "RightFoot"),
    "left_ankle": ("left_foot", "LeftToeBase"),
    "right_ankle": ("right_foot", "RightToeBase"),
    "left_collar": ("left_shoulder", "LeftArm"),
    "right_collar": ("right_shoulder", "RightArm"),
    "left_shoulder": ("left_elbow", "LeftForeArm"),
    "right_shoulder": ("right_elbow", "RightForeArm"),
    "left_elbow": ("left_wrist", "LeftHand"),
    "right_elbow": ("right_wrist", "RightHand"),
    "left_wrist": ("left_hand", "LeftHandEnd"),
    "right_wrist": ("right_hand", "RightHandEnd"),
}


def _canonical_rest() -> dict[str, np.ndarray]:
    """Rest positions of the canonical joints and their end sites, by body-point name."""
    from animgan.core import skeleton as sk

    rest = sk.rest_positions()
    out = {n: rest[i] for i, n in enumerate(sk.JOINTS)}
    for j, off in sk.END_SITES.items():
        out[sk.JOINTS[j] + "End"] = rest[j] + np.asarray(off)
    return out


def canonical_to_smpl(rotations: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Canonical clips -> SMPL parameters on the mean template, Y up: (T, 24, 3) axis-angle local
    rotations and (T, 3) trans.  Each SMPL joint takes its canonical joint's world rotation,
    turned at rest so SMPL's rest bone lies along the canonical one: the limbs' directions are
    the canonical motion's exactly."""
    from animgan.core import skeleton as sk
    from animgan.ops import kinematics

    g, pos = kinematics.world_pose(np.asarray(rotations, np.float64), np.asarray(root, np.float64))
    rest_c = _canonical_rest()
    world = np.empty((len(g), len(PARENTS), 3, 3))
    for j, name in enumerate(JOINTS):
        fix = np.eye(3)
        if name in _BONE_ONTO:
            child, onto = _BONE_ONTO[name]
            d_s = MEAN_REST[J[child]] - MEAN_REST[j]
            d_c = rest_c[onto] - rest_c[_DRIVEN_BY[name]]
            fix = Rotation.align_vectors(d_c[None], d_s[None])[0].as_matrix()  # d_s onto d_c
        world[:, j] = g[:, sk.INDEX[_DRIVEN_BY[name]]] @ fix
    local = world.copy()
    for j, p in enumerate(PARENTS):
        if p >= 0:
            local[:, j] = np.swapaxes(world[:, p], -1, -2) @ world[:, j]
    rotvec = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec().reshape(len(g), len(PARENTS), 3)
    # the template's legs are not the canonical ones: scale the hips' path by their ratio, so the
    # reader's stride normalisation (canonical leg / source leg) gives the canonical path back
    from animgan.ops.retarget import CANONICAL_LEG, leg_length

    rest = {
        bp: MEAN_REST[J[POINT_JOINTS[bp]]][None]
        for bp in ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot")
    }
    scale = leg_length(rest) / CANONICAL_LEG
    return rotvec, pos[:, 0] * scale - MEAN_REST[0]


def write_sample(motion, folder: Path) -> list[Path]:
    """Sample-corpus writer: the first motion of each action as an AMASS take
    (`<sub-dataset>/<subject>/<take>_poses.npz`, SMPL-H layout, Z up) with the subject's shape.npz."""
    if not motion.name.endswith(SAMPLE_TAKE):
        return []
    rotvec, trans = canonical_to_smpl(motion.rotations, motion.root_position)
    to_z = Rotation.from_matrix(Z_UP_TO_Y_UP.T)  # Y-up world -> AMASS's Z-up world
    rotvec[:, 0] = (to_z * Rotation.from_rotvec(rotvec[:, 0])).as_rotvec()
    trans = (trans + MEAN_REST[0]) @ Z_UP_TO_Y_UP - MEAN_REST[0]  # the pelvis where it was
    poses = np.zeros((len(rotvec), 156))
    poses[:, :66] = rotvec[:, :BODY_JOINTS].reshape(len(rotvec), -1)
    take_dir = Path(folder) / "SampleSet" / motion.subject
    take_dir.mkdir(parents=True, exist_ok=True)
    path = take_dir / f"{motion.name}_poses.npz"
    betas = np.zeros(16)
    with atomic_open(path) as f:
        np.savez(
            f, poses=poses, trans=trans, betas=betas, mocap_framerate=np.float64(motion.fps), gender=np.str_("neutral")
        )
    shape = take_dir / "shape.npz"
    np.savez(shape, betas=betas, gender=np.str_("neutral"))
    side = write_labels(path, motion, "smpl-mean-template")
    return [path, shape, side]
