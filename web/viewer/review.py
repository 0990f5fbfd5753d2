"""The retargeting review's maths, pure numpy: the source take's points at the clip's frame times,
the turn and shift that put the source into the clip's frame, and per frame the angle between
each canonical bone and the source bone it was solved from (mean and worst over the bones).

A clip was turned about the vertical to face +Z at its first frame and moved over the origin
(`ops.clips.normalise`); its heading is arbitrary by design, so the review fits the one turn
about Y that best lays the source's bones onto the clip's (closed form), and the shift that
puts the scaled source hips on the clip's root on average.  Neither can hide a per-bone error:
one turn and one shift serve the whole clip."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from animgan.core import skeleton as sk

# Canonical point names of FK's output with end sites: the 21 joints, then the end sites.
CANONICAL_POINTS: tuple[str, ...] = tuple(sk.JOINTS) + tuple(sk.END_SITE_NAMES[sk.JOINTS[j]] for j in sk.END_SITES)
# (from point, to point): the bones whose direction the retargeting copies from the source (each
# joint's swing is matched exactly; the anti-alias filter is what remains).  The foot (ankle ->
# ball) is solved relative to the source's own flat-foot pitch, so its direction differs by
# design and is not compared.
BONES: tuple[tuple[str, str], ...] = (
    ("Hips", "Spine"),
    ("Spine", "Chest"),
    ("Chest", "Neck"),
    ("Neck", "Head"),
    ("Head", "HeadTop"),
) + tuple(
    (side + a, side + b)
    for side in ("Left", "Right")
    for a, b in (
        ("Shoulder", "Arm"),
        ("Arm", "ForeArm"),
        ("ForeArm", "Hand"),
        ("Hand", "HandEnd"),
        ("UpLeg", "Leg"),
        ("Leg", "Foot"),
        ("ToeBase", "ToeEnd"),
    )
)


def canonical_points(joints: np.ndarray) -> dict[str, np.ndarray]:
    """FK output with end sites (T, 26, 3) -> point name -> (T, 3)."""
    return {name: joints[:, k] for k, name in enumerate(CANONICAL_POINTS)}


def compared_bones(source_points: set[str] | dict) -> list[tuple[str, str]]:
    """The BONES whose two ends the source has (the review compares no invented bone)."""
    return [(a, b) for a, b in BONES if a in source_points and b in source_points]


def sample(times: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Linear interpolation of (F, ...) `values` at `times` to the times `at` (held at the ends)."""
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if len(times) == 1:
        return np.repeat(values[:1], len(at), axis=0)
    k = np.clip(np.searchsorted(times, at, side="right") - 1, 0, len(times) - 2)
    w = np.clip((at - times[k]) / (times[k + 1] - times[k]), 0.0, 1.0)
    w = w.reshape((-1,) + (1,) * (values.ndim - 1))
    return values[k] * (1.0 - w) + values[k + 1] * w


def unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, np.nan)


def directions(points: dict[str, np.ndarray], bones: list[tuple[str, str]]) -> np.ndarray:
    """Unit bone directions (T, B, 3); NaN where a point is missing or the bone has no length."""
    return unit(np.stack([points[b] - points[a] for a, b in bones], axis=1))


def yaw_matrix(theta: float) -> np.ndarray:
    """Rotation by `theta` radians about +Y (right-handed)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def fit_yaw(target: np.ndarray, source: np.ndarray) -> float:
    """The turn about Y taking the `source` directions closest to `target` (both (..., 3)):
    maximises sum target . R(theta) source, which is cos * (tx sx + tz sz) + sin * (tx sz - tz sx)."""
    ok = np.isfinite(target).all(-1) & np.isfinite(source).all(-1)
    t, s = target[ok], source[ok]
    if not len(t):
        return 0.0
    return float(
        np.arctan2(np.sum(t[:, 0] * s[:, 2] - t[:, 2] * s[:, 0]), np.sum(t[:, 0] * s[:, 0] + t[:, 2] * s[:, 2]))
    )


def angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Degrees between directions, over the last axis (NaN where either is NaN); atan2 of the
    cross and dot products, exact near 0 where arccos of the dot loses half the digits."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


@dataclass(frozen=True)
class Alignment:
    """Source metres -> the clip's frame: p' = scale * R(yaw) p + offset."""

    yaw: float  # radians about +Y
    scale: float  # canonical leg length / the source's
    offset: np.ndarray  # (3,)

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(points, dtype=np.float64) @ yaw_matrix(self.yaw).T + self.offset


@dataclass(frozen=True)
class BoneErrors:
    """Per clip frame, the angle between each compared canonical bone and its source bone."""

    bones: tuple[str, ...]  # "From->To"
    degrees: np.ndarray  # (T, B)
    mean: np.ndarray  # (T,) over the bones
    worst: np.ndarray  # (T,)
    worst_bone: np.ndarray  # (T,) index into bones (-1: no bone measured in that frame)

    def summary(self) -> dict:
        """The frames' median / p90 / max over every bone, and each bone's mean / p90 / max."""
        d = self.degrees
        finite = d[np.isfinite(d)]

        def stats(x: np.ndarray) -> dict:
            x = x[np.isfinite(x)]
            if not len(x):
                return {"mean": None, "median": None, "p90": None, "max": None}
            return {
                "mean": float(x.mean()),
                "median": float(np.median(x)),
                "p90": float(np.percentile(x, 90)),
                "max": float(x.max()),
            }

        per_bone = [{"bone": b, **stats(d[:, k])} for k, b in enumerate(self.bones)]
        per_bone.sort(key=lambda r: -1.0 if r["mean"] is None else -r["mean"])
        return {"all": stats(finite), "bones": per_bone}


def bone_errors(canonical: dict[str, np.ndarray], source: dict[str, np.ndarray], yaw: float) -> BoneErrors:
    """The angles after turning the source by `yaw` (the bones both sides have)."""
    bones = compared_bones(source)
    c = directions(canonical, bones)
    s = directions(source, bones) @ yaw_matrix(yaw).T
    deg = angles_deg(c, s)
    measured = np.isfinite(deg)
    any_bone = measured.any(axis=1)
    count = np.maximum(measured.sum(axis=1), 1)
    mean = np.where(any_bone, np.where(measured, deg, 0.0).sum(axis=1) / count, np.nan)
    filled = np.where(measured, deg, -1.0)
    if bones:
        worst = np.where(any_bone, filled.max(axis=1), np.nan)
        worst_bone = np.where(any_bone, filled.argmax(axis=1), -1)
    else:
        worst, worst_bone = np.full(len(deg), np.nan), np.full(len(deg), -1)
    return BoneErrors(tuple(f"{a}->{b}" for a, b in bones), deg, mean, worst, worst_bone)


def review(
    canonical_joints: np.ndarray,
    root: np.ndarray,
    source_points: dict[str, np.ndarray],
    scale: float,
) -> tuple[BoneErrors, Alignment]:
    """Compare a clip with its source, sampled at the clip's frames.  `canonical_joints`: FK with
    end sites (T, 26, 3); `root`: (T, 3); `source_points`: point name -> (T, 3) metres at the
    clip's frame times (unfiltered); `scale`: canonical leg / source leg."""
    canonical = canonical_points(canonical_joints)
    bones = compared_bones(source_points)
    yaw = fit_yaw(directions(canonical, bones), directions(source_points, bones)) if bones else 0.0
    hips = np.asarray(source_points["Hips"], dtype=np.float64)
    offset = np.nanmean(root - scale * hips @ yaw_matrix(yaw).T, axis=0)
    return bone_errors(canonical, source_points, yaw), Alignment(yaw, float(scale), np.nan_to_num(offset))
