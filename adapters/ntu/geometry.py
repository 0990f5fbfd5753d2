"""Kinect camera space to world: gravity's up estimated from the bodies, the camera's pitch undone,
and the canonical body points taken from the Kinect joints."""

from __future__ import annotations

import numpy as np

from animgan.adapters.ntu.denoise import Body
from animgan.formats.ntu_skeleton import K
from animgan.ops.retarget import (  # the canonical Spine/Chest along hips -> neck
    CHEST_FRACTION,
    SPINE_FRACTION,
    along_chain,
)

# Canonical body point <- Kinect joint.  SpineShoulder is the neck base (canonical Neck); Kinect's
# Neck joint sits at the top of the cervical spine (canonical Head joint); Kinect's Head is the
# head centre, on the head's axis, so it stands in for HeadTop (only its direction is used).
# HandLeft (palm centre) gives the hand's direction; hand tips and thumbs are dropped (noisy, and
# the thumb-derived palm normal was not verified against anything), as are clavicles, which
# Kinect does not track: the retargeting stage places them at its rest offset.
POINT_JOINTS: dict[str, str] = {
    "Hips": "SpineBase",
    "Neck": "SpineShoulder",
    "Head": "Neck",
    "HeadTop": "Head",
    **{
        f"{s}{c}": f"{k}{s}"
        for s in ("Left", "Right")
        for c, k in (
            ("Arm", "Shoulder"),
            ("ForeArm", "Elbow"),
            ("Hand", "Wrist"),
            ("HandEnd", "Hand"),
            ("UpLeg", "Hip"),
            ("Leg", "Knee"),
            ("Foot", "Ankle"),
            ("ToeBase", "Foot"),
        )
    },
}
SPINE_CHAIN = ("SpineBase", "SpineMid", "SpineShoulder")


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, np.nan)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(_unit(a) * _unit(b), axis=-1), -1, 1)))


STANDING_MAX_DEG = 20.0  # knee and hip bend below which a frame counts as standing
MIN_STANDING_FRAMES = 15  # half a second
MAX_TILT_DEG = 40.0  # NTU cameras are pitched far less: a larger estimate is a posture


def estimate_up(bodies: list[Body]) -> tuple[np.ndarray, str]:
    """Gravity's up in camera space, from the bodies, and how it was found.

    In standing frames (straight knees, trunk in line with the legs) the ankles -> neck-base line
    is vertical; without enough of them the trunk (spine base -> neck base) is used."""
    xyz = np.concatenate([np.where((b.state > 0)[..., None], b.xyz, np.nan) for b in bodies])
    ankles = 0.5 * (xyz[:, K["AnkleLeft"]] + xyz[:, K["AnkleRight"]])
    trunk = xyz[:, K["SpineShoulder"]] - xyz[:, K["SpineBase"]]
    legs = xyz[:, K["SpineBase"]] - ankles
    bend = [
        _angle(xyz[:, K[f"Knee{s}"]] - xyz[:, K[f"Hip{s}"]], xyz[:, K[f"Ankle{s}"]] - xyz[:, K[f"Knee{s}"]])
        for s in ("Left", "Right")
    ] + [_angle(trunk, legs)]
    standing = np.all(np.stack(bend) < STANDING_MAX_DEG, axis=0)
    if standing.sum() >= MIN_STANDING_FRAMES:
        cues, how = _unit(xyz[standing, K["SpineShoulder"]] - ankles[standing]), "standing-frames"
    else:
        cues, how = _unit(trunk), "trunk"
    cues = cues[np.isfinite(cues).all(axis=1)]
    if len(cues) == 0:
        return np.array([0.0, 1.0, 0.0]), "none"
    up = np.median(cues, axis=0)
    return up / np.linalg.norm(up), how


def camera_to_world(up: np.ndarray) -> tuple[np.ndarray, float]:
    """Undo the camera's pitch: the rotation about the camera's X axis that brings `up` into the
    Y-X plane, and its angle in degrees.  Roll is left alone: the sensors stand on level tripods,
    and a sideways component of `up` is the person's lean, not the camera's."""
    pitch = float(np.arctan2(-up[2], up[1]))
    c, s = np.cos(pitch), np.sin(pitch)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]), float(np.degrees(pitch))


def body_points(xyz: np.ndarray) -> dict[str, np.ndarray]:
    """Canonical body points from Kinect joints (F, 25, 3), already in world axes."""
    pts = {name: xyz[:, K[joint]] for name, joint in POINT_JOINTS.items()}
    chain = [xyz[:, K[j]] for j in SPINE_CHAIN]
    pts["Spine"] = along_chain(chain, SPINE_FRACTION)
    pts["Chest"] = along_chain(chain, CHEST_FRACTION)
    return pts
