"""The lifter's 2D input and 3D output as arrays: the OpenPose COCO-18 keypoint layout, the
canonical points the lifter predicts, and the per-window 2D normalisation that training
(`animgan.pipeline.lifting`) and inference (`animgan.adapters.lifter`) share.

2D normalisation (`normalise_2d`): each frame is centred on its hip midpoint; the whole window is
divided by one scale, the median over its frames of the RMS distance of the seen points from the
hips (a person's size in pixels, whatever the camera distance or focal length; the torso length
was tried first and collapses when the torso points at the camera, which gave rare frames with
errors of metres).  The hip track relative to the window's centre frame is an extra input
(motion cues).
"""

from __future__ import annotations

import numpy as np

from animgan.core import skeleton as sk

INPUT_NAME, OUTPUT_NAME = "keypoints", "joints"
FPS = 5.0

COCO18: tuple[str, ...] = (
    "Nose",
    "Neck",
    "RShoulder",
    "RElbow",
    "RWrist",
    "LShoulder",
    "LElbow",
    "LWrist",
    "RHip",
    "RKnee",
    "RAnkle",
    "LHip",
    "LKnee",
    "LAnkle",
    "REye",
    "LEye",
    "REar",
    "LEar",
)
N_KP = len(COCO18)
KP = {n: i for i, n in enumerate(COCO18)}
# BODY_25 index of each COCO-18 point (docs/formats.md#body25-to-coco18: same order except MidHip at 8).
BODY25_TO_COCO18 = (0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18)

# COCO-18 points that are canonical joints.
JOINT_OF = {
    "Neck": "Neck",
    "RShoulder": "RightArm",
    "RElbow": "RightForeArm",
    "RWrist": "RightHand",
    "LShoulder": "LeftArm",
    "LElbow": "LeftForeArm",
    "LWrist": "LeftHand",
    "RHip": "RightUpLeg",
    "RKnee": "RightLeg",
    "RAnkle": "RightFoot",
    "LHip": "LeftUpLeg",
    "LKnee": "LeftLeg",
    "LAnkle": "LeftFoot",
}
# Face points in the Head joint's frame (x = the head's left, y = up to the crown, z = forward),
# metres from the Head joint (chin height): for a 1.75 m adult the eyes are ~0.11 m above the
# chin and ~0.08 m in front of the neck axis, the ears ~0.075 m to each side just behind it.
FACE_OFFSETS = {
    "Nose": (0.0, 0.085, 0.105),
    "REye": (-0.032, 0.115, 0.08),
    "LEye": (0.032, 0.115, 0.08),
    "REar": (-0.075, 0.10, -0.005),
    "LEar": (0.075, 0.10, -0.005),
}
# The 26 points forward kinematics gives (joints, then end sites), and the 25 the lifter predicts.
POINT_NAMES: tuple[str, ...] = sk.JOINTS + tuple(sk.END_SITE_NAMES[sk.JOINTS[j]] for j in sk.END_SITES)
OUTPUT_POINTS: tuple[str, ...] = POINT_NAMES[1:]
N_OUT = len(OUTPUT_POINTS)
HIP_L, HIP_R, NECK = KP["LHip"], KP["RHip"], KP["Neck"]


def swap_side(name: str) -> str:
    """The left/right counterpart of a point name (canonical 'Left...' or OpenPose 'L...')."""
    for a, b in (("Left", "Right"), ("Right", "Left")):
        if name.startswith(a):
            return b + name[len(a) :]
    if len(name) > 1 and name[0] in "LR" and name[1].isupper():
        return {"L": "R", "R": "L"}[name[0]] + name[1:]
    return name


MIRROR_POINTS = [POINT_NAMES.index(swap_side(n)) for n in POINT_NAMES]
MIRROR_KP = [KP[swap_side(n)] for n in COCO18]
NEVER_DROPPED = (HIP_L, HIP_R, NECK)
UP = np.array([0.0, 1.0, 0.0])
CLIP = 8.0  # normalised 2D coordinates are clipped to +-CLIP radii


def normalise_2d(kp: np.ndarray) -> np.ndarray:
    """Windows of 2D keypoints (N, W, 18, 3: x, y pixels, confidence; 0 = missing) -> the model
    input (N, W, 18 * 3 + 2) float32: hip-centred points over the window's median body radius,
    a 0/1 visibility flag, and the hip track relative to the centre frame."""
    kp = np.asarray(kp, dtype=np.float64)
    xy, seen = kp[..., :2], kp[..., 2] > 0
    hips = 0.5 * (xy[..., HIP_L, :] + xy[..., HIP_R, :])  # (N, W, 2)
    ok = seen[..., HIP_L] & seen[..., HIP_R] & seen[..., NECK]
    # RMS radius of the seen points about the hips: unlike the torso length it does not collapse
    # when the torso points at the camera (a person lying along the line of sight, bending over).
    d2 = np.where(seen, np.sum((xy - hips[..., None, :]) ** 2, axis=-1), 0.0)
    radius = np.sqrt(d2.sum(-1) / np.maximum(seen.sum(-1), 1))
    radius = np.where(ok & (radius > 1e-6), radius, np.nan)
    with np.errstate(all="ignore"):
        scale = np.nanmedian(radius, axis=1)
    scale = np.where(np.isfinite(scale) & (scale > 1e-6), scale, 1.0)[:, None, None]
    rel = (xy - hips[..., None, :]) / scale[..., None]
    rel = np.where(seen[..., None], rel, 0.0)
    c = kp.shape[1] // 2
    track = (hips - hips[:, c : c + 1]) / scale
    track = np.where(ok[..., None], track, 0.0)
    rel, track = np.clip(rel, -CLIP, CLIP), np.clip(track, -CLIP, CLIP)  # bounded input, bounded output
    feats = np.concatenate([rel, seen[..., None].astype(np.float64)], axis=-1).reshape(kp.shape[:2] + (-1,))
    return np.concatenate([feats, track], axis=-1).astype(np.float32)


def windows(n: int, window: int) -> np.ndarray:
    """(n, window) frame indices of the window centred on each frame, edges repeated."""
    k = window // 2
    return np.clip(np.arange(n)[:, None] + np.arange(-k, k + 1)[None, :], 0, n - 1)
