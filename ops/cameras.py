"""Synthetic 2D views of canonical clips: the clip's 26 points, COCO-18 keypoints in 3D (the face
placed in the Head joint's frame), and random pinhole cameras around the person that project
them - what the 2D -> 3D lifter (`animgan.pipeline.lifting`) trains on."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from animgan.core import skeleton as sk
from animgan.ops import kinematics
from animgan.ops.pose2d import FACE_OFFSETS, JOINT_OF, KP, N_KP, UP


def clip_points(rotations: np.ndarray, root_position: np.ndarray) -> np.ndarray:
    """A clip's 26 canonical points (T, 26, 3): joints then end sites."""
    return kinematics.forward_kinematics(rotations, root_position, with_end_sites=True)


def coco18_from_points(points: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """(..., 26, 3) canonical points and (..., 21, 4) local rotations -> (..., 18, 3) COCO-18 in 3D."""
    lead = points.shape[:-2]
    g_head = kinematics.global_rotations(rotations.reshape(-1, sk.N_JOINTS, 4))[:, sk.INDEX["Head"]]
    g_head = g_head.reshape(lead + (3, 3))
    head = points[..., sk.INDEX["Head"], :]
    out = np.empty(lead + (N_KP, 3))
    for kp, joint in JOINT_OF.items():
        out[..., KP[kp], :] = points[..., sk.INDEX[joint], :]
    for kp, off in FACE_OFFSETS.items():
        out[..., KP[kp], :] = head + np.einsum("...ij,j->...i", g_head, np.asarray(off))
    return out


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by `angle` about coordinate axis `axis`."""
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(angle.shape + (3, 3))
    i, j = [k for k in range(3) if k != axis]
    m[:, axis, axis] = 1.0
    m[:, i, i], m[:, i, j], m[:, j, i], m[:, j, j] = c, -s, s, c
    return m


@dataclass
class Cameras:
    """N pinhole cameras: world -> camera rotation (rows: x right, y down, z forward), centre, focal."""

    rotation: np.ndarray  # (N, 3, 3)
    centre: np.ndarray  # (N, 3)
    focal: np.ndarray  # (N,) pixels, for an image 1000 px wide

    def project(self, p: np.ndarray) -> np.ndarray:
        """World points (N, ..., 3) -> pixels (N, ..., 2), perspective."""
        shape = (len(p),) + (1,) * (p.ndim - 2) + (3,)
        cam = np.einsum("nij,n...j->n...i", self.rotation, p - self.centre.reshape(shape))
        z = np.maximum(cam[..., 2:], 1e-3)
        return self.focal.reshape(shape[:-1] + (1,)) * cam[..., :2] / z

    def upright(self) -> np.ndarray:
        """(N, 3, 3) world -> upright camera frame (X horizontal right, Y up, Z toward the camera)."""
        fwd = self.rotation[:, 2].copy()
        fwd[:, 1] = 0.0
        h = unit(fwd)
        x = unit(np.cross(h, UP))
        return np.stack([x, np.broadcast_to(UP, x.shape), -h], axis=1)


def random_cameras(target: np.ndarray, rng: np.random.Generator) -> Cameras:
    """Cameras looking at `target` (N, 3) from all round: yaw 0-360, pitch -10..+30 deg (above
    the hips, looking down), 2.5-8 m away, 40-80 deg field of view, +-5 deg roll, +-10 deg aim
    jitter (the person off the image centre)."""
    n = len(target)
    yaw = rng.uniform(0, 2 * np.pi, n)
    pitch = np.radians(rng.uniform(-10, 30, n))
    dist = rng.uniform(2.5, 8.0, n)
    fov = np.radians(rng.uniform(40, 80, n))
    direction = np.stack([np.cos(pitch) * np.sin(yaw), np.sin(pitch), np.cos(pitch) * np.cos(yaw)], axis=1)
    centre = target + dist[:, None] * direction
    fwd = unit(target - centre)
    right = unit(np.cross(fwd, UP))
    down = np.cross(fwd, right)
    base = np.stack([right, down, fwd], axis=1)
    jitter = (
        axis_rotation(2, np.radians(rng.uniform(-5, 5, n)))
        @ axis_rotation(0, np.radians(rng.uniform(-10, 10, n)))
        @ axis_rotation(1, np.radians(rng.uniform(-10, 10, n)))
    )
    return Cameras(rotation=jitter @ base, centre=centre, focal=500.0 / np.tan(fov / 2))
