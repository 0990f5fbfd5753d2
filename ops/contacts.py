"""Feet and the floor: contacts (in a source take and in a canonical clip), toes that bend level on
the floor, and the foot-skate cleanup of generated clips, where a foot that should stand still is
held still by leg IK.

Ingest (`ops.clips`) uses `source_contacts` to set a clip's floor and `level_toes` for toes the
source does not measure.  Generated clips slide their feet (the generator knows rotations, not where the ground is).  The
cleanup finds contacts - frames where a foot is near the ground and moving slowly - and, over
each run of contact frames, holds the ankle at the run's mean ground position (its height is
kept), solving the hip and knee by analytic two-bone IK in the leg's own bend plane and keeping
the foot's world orientation, so the toes stay put with it.  The frame on each side of a run
moves half way, so a plant does not pop in.  Root, spine and arms are untouched; bone lengths
cannot change (only rotations are edited).

Thresholds are those of the evaluation's foot metrics (`model.evaluate`): within 5 cm of the
joint's rest height; "slow" is under 1 m/s horizontally, which a walking foot's swing (3-5 m/s)
never is and a sliding planted foot (the generator's ~0.5 m/s) is.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.core import skeleton as sk
from animgan.ops import kinematics
from animgan.ops import quaternion as quat

CONTACT_HEIGHT_M = 0.05
CONTACT_SPEED_MS = 1.0
MIN_RUN = 2  # a single contact frame has nothing to slide against
_REST = sk.rest_positions()
LEGS = tuple(
    (sk.INDEX[s + "UpLeg"], sk.INDEX[s + "Leg"], sk.INDEX[s + "Foot"], sk.INDEX[s + "ToeBase"])
    for s in ("Left", "Right")
)
TOE_DIR = sk.END_SITES[sk.INDEX["LeftToeBase"]] / np.linalg.norm(sk.END_SITES[sk.INDEX["LeftToeBase"]])


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (T, 3, 3) about unit axes (T, 3) by angles (T,)."""
    return Rotation.from_rotvec(axis * np.asarray(angle)[:, None]).as_matrix()


def foot_contacts(pos: np.ndarray, fps: float) -> np.ndarray:
    """(T, 2) bool, left and right: the ankle or the toe within CONTACT_HEIGHT_M of its rest
    height and the ankle slower than CONTACT_SPEED_MS over the ground, in runs of MIN_RUN frames
    or more.  `pos` is (T, 21, 3) world joint positions."""
    T = len(pos)
    out = np.zeros((T, 2), dtype=bool)
    if T < MIN_RUN:
        return out
    low = height_above_stance(pos) < CONTACT_HEIGHT_M
    for k, (_, _, ankle, _) in enumerate(LEGS):
        speed = np.linalg.norm(np.gradient(pos[:, ankle, [0, 2]], axis=0), axis=-1) * fps
        out[:, k] = _long_runs(low[:, k] & (speed < CONTACT_SPEED_MS), MIN_RUN)
    return out


def source_contacts(points: dict[str, np.ndarray], fps: float) -> np.ndarray:
    """(T, 2) bool, left and right: where a take's own feet touch its floor.  A foot's lowest
    point (the ball when the source has it, else the ankle) within CONTACT_HEIGHT_M of the
    take's floor (the 2nd percentile of those points' heights: one low outlier does not set it)
    and slower than CONTACT_SPEED_MS over it.  On the source's points (metres, Y up), before any
    retargeting, so the canonical skeleton's other foot proportions do not enter."""
    refs = [points.get(s + "ToeBase", points[s + "Foot"]) for s in ("Left", "Right")]
    heights = np.concatenate([r[:, 1] for r in refs])
    out = np.zeros((len(refs[0]), 2), dtype=bool)
    if not np.isfinite(heights).any() or len(refs[0]) < 2:
        return out
    floor = np.nanpercentile(heights, 2)
    for k, r in enumerate(refs):
        speed = np.linalg.norm(np.gradient(r[:, [0, 2]], axis=0), axis=-1) * fps
        with np.errstate(invalid="ignore"):
            out[:, k] = (r[:, 1] - floor < CONTACT_HEIGHT_M) & (speed < CONTACT_SPEED_MS)
    return out


def height_above_stance(pos: np.ndarray) -> np.ndarray:
    """(T, 2): how far each canonical foot is above standing flat (its ankle or ball, whichever is
    nearer its rest height), from world joint positions (T, 21, 3)."""
    return np.stack(
        [np.minimum(pos[:, ankle, 1] - _REST[ankle, 1], pos[:, toe, 1] - _REST[toe, 1]) for _, _, ankle, toe in LEGS],
        axis=1,
    )


def level_toes(rotations: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Local rotations (T, 21, 4) with toes that would dig into the floor (y = 0) bent up to
    level wherever the ball of the foot is on it (within CONTACT_HEIGHT_M), as toes bend at
    push-off.  For sources that do not measure the toes: their canonical toes are rigid with the
    foot, and a foot pitched for push-off would put its toe tips ~7 cm into the floor."""
    rot = np.array(rotations, dtype=np.float64, copy=True)
    g, pos = kinematics.world_pose(rot, root)
    bent: list[tuple[np.ndarray, int, np.ndarray]] = []
    for _, _, ankle, toe in LEGS:
        d = g[:, toe] @ TOE_DIR
        bend = (d[:, 1] < 0) & (pos[:, toe, 1] < CONTACT_HEIGHT_M)
        if not bend.any():
            continue
        level = d[bend] * np.array([1.0, 0.0, 1.0])
        up = _axis_angle(_unit(np.cross(d[bend], level)), np.arcsin(np.clip(-d[bend, 1], 0.0, 1.0)))
        bent.append((bend, toe, np.swapaxes(g[bend, ankle], -1, -2) @ up @ g[bend, toe]))
    if bent:
        # both feet's matrices in one call (0.12 ms a call, timed); each matrix converts on its own
        q = quat.from_matrix(np.concatenate([local for _, _, local in bent]))
        at = np.cumsum([0] + [len(local) for _, _, local in bent])
        for (bend, toe, _), a, b in zip(bent, at[:-1], at[1:]):
            rot[bend, toe] = q[a:b]
    return rot


def _long_runs(mask: np.ndarray, min_len: int) -> np.ndarray:
    """`mask` with its True runs shorter than `min_len` cleared."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    keep = np.zeros_like(mask)
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a >= min_len:
            keep[a:b] = True
    return keep


def ankle_targets(ankle: np.ndarray, contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each frame's ankle should be (T, 3) and which frames change: within a contact run
    the run's mean ground position (x, z) at the frame's own height; the frame before and after
    a run half way there."""
    run = np.cumsum(np.diff(np.concatenate([[False], contact]).astype(np.int8)) == 1) * contact
    target = ankle.copy()
    if not contact.any():
        return target, np.zeros(len(ankle), dtype=bool)
    n = run.max() + 1
    counts = np.bincount(run, minlength=n).astype(np.float64)
    for axis in (0, 2):
        mean = np.bincount(run, weights=ankle[:, axis], minlength=n) / np.maximum(counts, 1)
        target[contact, axis] = mean[run[contact]]
    moved = contact.copy()
    for shift in (1, -1):  # the neighbours of each run, when not in a run themselves
        nb = np.roll(contact, shift) & ~contact
        nb[0 if shift == 1 else -1] = False
        src = np.flatnonzero(nb) - shift  # the run frame beside it
        target[nb, 0] = 0.5 * (ankle[nb, 0] + target[src, 0])
        target[nb, 2] = 0.5 * (ankle[nb, 2] + target[src, 2])
        moved |= nb
    return target, moved


def two_bone_ik(
    rotations: np.ndarray, root: np.ndarray, leg: tuple[int, int, int, int], target: np.ndarray, frames: np.ndarray
) -> np.ndarray:
    """Local rotations (T, 21, 4) with the leg's hip and knee turned so its ankle reaches `target`
    (T, 3) at `frames` (or as close as the leg's length allows), bending in the leg's current
    plane, with the foot's world orientation kept.  Other joints and frames are unchanged."""
    hip, knee, ankle, _ = leg
    out = np.array(rotations, dtype=np.float64, copy=True)
    if not frames.any():
        return out
    rot, t = out[frames], target[frames]
    g, p = kinematics.world_pose(rot, root[frames])
    a, b, c = p[:, hip], p[:, knee], p[:, ankle]
    l_ab, l_bc = np.linalg.norm(sk.OFFSETS[knee]), np.linalg.norm(sk.OFFSETS[ankle])
    l_at = np.clip(np.linalg.norm(t - a, axis=-1), abs(l_ab - l_bc) + 1e-4, l_ab + l_bc - 1e-4)

    def angle(u, v):
        return np.arccos(np.clip(np.sum(_unit(u) * _unit(v), -1), -1.0, 1.0))

    ac_ab0, ba_bc0, ac_at0 = angle(c - a, b - a), angle(a - b, c - b), angle(c - a, t - a)
    ac_ab1 = np.arccos(np.clip((l_bc**2 - l_ab**2 - l_at**2) / (-2 * l_ab * l_at), -1, 1))
    ba_bc1 = np.arccos(np.clip((l_at**2 - l_ab**2 - l_bc**2) / (-2 * l_ab * l_bc), -1, 1))
    bend = np.cross(c - a, b - a)
    # a straight leg has no bend plane: the knee's hinge (its local X) stands in for it
    straight = np.linalg.norm(bend, axis=-1) < 1e-6
    bend[straight] = -g[straight, knee, :, 0]
    axis0, axis1 = _unit(bend), _unit(np.cross(c - a, t - a))
    # In world terms: bend the knee and the hip in the leg's plane (about axis0) so hip-to-ankle
    # has the target's length and its old direction, then swing it onto the target (axis1).
    # A world rotation A of a joint with world rotation G is the local change G^T A G.
    ga, gb = g[:, hip], g[:, knee]
    to_local = lambda G, A: np.swapaxes(G, -1, -2) @ A @ G  # noqa: E731
    m = quat.to_matrix(rot[:, [hip, knee, ankle]])
    m_hip = m[:, 0] @ to_local(ga, _axis_angle(axis1, ac_at0) @ _axis_angle(axis0, ac_ab1 - ac_ab0))
    m_knee = m[:, 1] @ to_local(gb, _axis_angle(axis0, ba_bc1 - ba_bc0))
    parent = g[:, sk.PARENTS[hip]]
    g_knee = parent @ m_hip @ m_knee
    m_ankle = np.swapaxes(g_knee, -1, -2) @ g[:, ankle]  # the foot keeps its world rotation
    rot[:, [hip, knee, ankle]] = quat.from_matrix(np.stack([m_hip, m_knee, m_ankle], axis=1))
    out[frames] = rot
    return out


def clean_foot_skating(rotations: np.ndarray, root: np.ndarray, fps: float) -> tuple[np.ndarray, dict]:
    """Plant the feet where they touch the ground (module docstring).  Returns the new local
    rotations (T, 21, 4), sign-continuous, and what was done: contact fraction per foot and the
    frames edited."""
    rot = np.asarray(rotations, dtype=np.float64)
    root = np.asarray(root, dtype=np.float64)
    pos = kinematics.forward_kinematics(rot, root)
    contact = foot_contacts(pos, fps)
    edited = 0
    for k, leg in enumerate(LEGS):
        target, moved = ankle_targets(pos[:, leg[2]], contact[:, k])
        rot = two_bone_ik(rot, root, leg, target, moved)
        edited += int(moved.sum())
    return quat.make_continuous(rot), {
        "contact_left": float(contact[:, 0].mean()) if len(rot) else 0.0,
        "contact_right": float(contact[:, 1].mean()) if len(rot) else 0.0,
        "frames_edited": edited,
    }
