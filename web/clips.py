"""A clip as the 3D player draws it: world positions of the canonical joints and end sites per
frame (forward kinematics here, once, not in the browser), the bones between them and the rate."""

from __future__ import annotations

import numpy as np

from animgan.ops import kinematics

CANONICAL_BONES = kinematics.FIGURE_BONES


def payload_from_positions(
    positions: np.ndarray, bones: list[tuple[int, int]], fps: float, title: str, **extra
) -> dict:
    """The player's JSON for points already in world space: (T, P, 3) metres, Y up."""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3 or len(pos) == 0:
        raise ValueError(f"positions must be (frames, points, 3), got {pos.shape}")
    return {
        "title": title,
        "fps": float(fps),
        "n_frames": int(pos.shape[0]),
        "n_points": int(pos.shape[1]),
        "bones": [[int(j), int(p)] for j, p in bones],
        # millimetres are finer than any skeleton drawn on a screen; halves the JSON
        "positions": np.round(pos, 4).reshape(-1).tolist(),
        **extra,
    }


def payload(rotations: np.ndarray, root_position: np.ndarray, fps: float, title: str, **extra) -> dict:
    """The player's JSON for a canonical clip: (T, 21, 4) local quaternions and (T, 3) root."""
    pos = kinematics.forward_kinematics(
        np.asarray(rotations, np.float64), np.asarray(root_position, np.float64), with_end_sites=True
    )
    return payload_from_positions(pos, CANONICAL_BONES, fps, title, **extra)
