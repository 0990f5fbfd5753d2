"""The sample corpus's NTU RGB+D files: motions with a fitting NTU action class as 30 fps
Kinect v2 `.skeleton` files seen by a pitched camera, written with `animgan.formats.ntu_skeleton`'s
`.skeleton` writer under animgan's own setup number (`SAMPLE_SETUP`)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from animgan.adapters.ntu.geometry import POINT_JOINTS
from animgan.adapters.ntu.labels import SAMPLE_SETUP
from animgan.core import skeleton as sk
from animgan.core.files import atomic_write_text
from animgan.formats.ntu_skeleton import FPS, N_JOINTS, K, KinectBody, format_skeleton
from animgan.ops import kinematics
from animgan.ops.retarget import along_chain


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, np.nan)


SAMPLE_CLASSES = {"wave": 23, "jump": 27, "squat": 80}  # hand waving, jump up, squat down
SAMPLE_CAMERA = (1.0, 10.0, 3.2)  # camera height (m), pitch down (degrees), subject distance (m)


def sample_name(motion) -> str | None:
    """The SsssCcccPpppRrrrAaaa stem a sample motion is written under, None if no NTU class fits
    (walking and running sources move through the room, turning has no class)."""
    action = SAMPLE_CLASSES.get(motion.label)
    if action is None:
        return None
    digits = re.findall(r"\d+", motion.subject or "0")
    performer = 900 + (int(digits[-1]) if digits else 0) % 100
    take = re.findall(r"\d+", motion.name)
    replication = (int(take[-1]) if take else 0) % 999 + 1
    camera = (sum(map(ord, motion.style)) % 3) + 1
    return f"S{SAMPLE_SETUP:03d}C{camera:03d}P{performer:03d}R{replication:03d}A{action:03d}"


def sample_camera_rotation() -> tuple[np.ndarray, np.ndarray]:
    """World (Y up, subject facing +Z) -> camera: (3x3, offset).  The subject faces the camera."""
    height, pitch, dist = SAMPLE_CAMERA
    face = np.diag([-1.0, 1.0, -1.0])  # 180 degrees about Y
    th = np.radians(pitch)
    cam = np.array([[1, 0, 0], [0, np.cos(th), np.sin(th)], [0, -np.sin(th), np.cos(th)]])
    return cam @ face, cam @ np.array([0.0, -height, dist])


def canonical_to_kinect(points: dict[str, np.ndarray], thumb_side: dict[str, np.ndarray]) -> np.ndarray:
    """Kinect joints (T, 25, 3) from canonical body points (world, Y up): the inverse of the
    adapter's `POINT_JOINTS` mapping, with the joints canonical skeletons lack synthesised along
    their bones."""
    T = len(points["Hips"])
    out = np.zeros((T, N_JOINTS, 3))
    for name, joint in POINT_JOINTS.items():
        if name in ("HeadTop", "LeftHandEnd", "RightHandEnd"):
            continue
        out[:, K[joint]] = points[name]
    chain = [points[n] for n in ("Hips", "Spine", "Chest", "Neck")]
    out[:, K["SpineMid"]] = along_chain(chain, 0.5)
    out[:, K["Head"]] = points["Head"] + 0.5 * (points["HeadTop"] - points["Head"])  # head centre
    for s in ("Left", "Right"):
        wrist, end = points[f"{s}Hand"], points[f"{s}HandEnd"]
        out[:, K[f"Hand{s}"]] = wrist + 0.5 * (end - wrist)  # palm centre
        out[:, K[f"HandTip{s}"]] = end
        out[:, K[f"Thumb{s}"]] = wrist + 0.35 * (end - wrist) + 0.04 * thumb_side[s]
    return out


def write_sample(motion, folder: Path) -> list[Path]:
    """Sample-corpus writer: motions with a fitting NTU class as 30 fps `.skeleton` files."""
    stem = sample_name(motion)
    if stem is None:
        return []
    t_src = motion.times
    t = np.arange(0.0, t_src[-1] + 1e-9, 1.0 / FPS)
    src = motion.points()
    g = kinematics.global_rotations(motion.rotations)
    # The thumb side of each hand: its rest-pose forward (+Z) carried by the hand's rotation.
    side = {s: g[:, sk.INDEX[f"{s}Hand"]] @ np.array([0.0, 0.0, 1.0]) for s in ("Left", "Right")}

    def at30(v: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(t, t_src, v[:, c]) for c in range(3)], axis=1)

    pts = {n: at30(v) for n, v in src.items()}
    thumb = {s: _unit(at30(v)) for s, v in side.items()}
    world = canonical_to_kinect(pts, thumb)
    rot, off = sample_camera_rotation()
    cam = world @ rot.T + off
    body = KinectBody(str(72057594037927936 + sum(map(ord, motion.name))), np.arange(len(t)), cam)
    path = Path(folder) / f"{stem}.skeleton"
    atomic_write_text(path, format_skeleton(len(t), [body]))
    return [path]
