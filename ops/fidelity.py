"""How faithfully a canonical clip keeps its source: bone-direction angles at the same instant."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import interp1d

from animgan.core import skeleton as sk
from animgan.core.motion import Take
from animgan.ops import kinematics, resample, retarget
from animgan.ops.clips import fill_gaps

# canonical bone (parent joint, child joint) -> the source body points at its ends
BONES = tuple((b.parent, b.child) for b in sk.LIMB_BONES) + (("Hips", "Spine"), ("Chest", "Neck"))


def bone_direction_errors(take: Take, bones=None) -> dict[str, np.ndarray]:
    """Degrees between each source bone and the matching canonical bone at every 5 fps frame.

    The source is sampled at the output times without filtering, so the low-pass counts
    against the result; the canonical bones come from FK with the standard limb lengths."""
    bones = bones or tuple((b.parent, b.child) for b in sk.LIMB_BONES)
    names = [n for n in retarget.BODY_POINTS if n in take.points]
    times = np.asarray(take.times, dtype=float)
    stack = np.stack([fill_gaps(np.asarray(take.points[n], dtype=float), times) for n in names], axis=1)
    new_t, pts = resample.resample(stack, take.times, take.source_fps)
    rot, hips = retarget.solve({n: pts[:, i] for i, n in enumerate(names)})
    fk = kinematics.forward_kinematics(rot, hips)
    raw = (
        interp1d(take.times, stack, axis=0, bounds_error=False, fill_value=(stack[0], stack[-1]))(new_t)
        if len(take.times) > 1
        else stack
    )
    src = {n: raw[:, i] for i, n in enumerate(names)}
    src = retarget.complete_points(src)
    out = {}
    for a, b in bones:
        s = src[b] - src[a]
        c = fk[:, sk.INDEX[b]] - fk[:, sk.INDEX[a]]
        cos = np.sum(s * c, axis=1) / (np.linalg.norm(s, axis=1) * np.linalg.norm(c, axis=1) + 1e-12)
        out[f"{a}->{b}"] = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    return out
