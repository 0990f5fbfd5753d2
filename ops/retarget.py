"""The one retargeting path every adapter shares: named body points -> canonical rotations.

Each canonical joint's world rotation is the rotation that takes its rest-pose frame onto a frame
measured in the source: the *swing* comes from the bone direction (joint -> child, matched
exactly) and the *twist* from a second direction (hip or shoulder line, the hinge of a limb, or a
marker on the head/hand when the source has one).  Local rotations follow from the parents'
world rotations; the canonical limb lengths are applied by forward kinematics afterwards, so a
clip keeps the source's bone directions but never its bone lengths.
"""

from __future__ import annotations

import numpy as np

from animgan.core import skeleton as sk

# the body points an adapter hands over: the contract, defined beside `Take`
from animgan.core.motion import BODY_POINTS, OPTIONAL, POINT_DEFINITIONS, REQUIRED  # noqa: F401
from animgan.ops import quaternion as quat

SPINE_FRACTION = float(
    np.linalg.norm(sk.OFFSETS[sk.INDEX["Spine"]])
    / (sk.rest_positions()[sk.INDEX["Neck"], 1] - sk.rest_positions()[0, 1])
)
CHEST_FRACTION = float(
    (sk.rest_positions()[sk.INDEX["Chest"], 1] - sk.rest_positions()[0, 1])
    / (sk.rest_positions()[sk.INDEX["Neck"], 1] - sk.rest_positions()[0, 1])
)

X, Y, Z = np.eye(3)
# rest-pose bone direction of each joint (joint -> first child), and the parent of every joint but the root
_REST_DIR = {j: sk.rest_positions()[c] - sk.rest_positions()[j] for j in range(sk.N_JOINTS) for c in sk.children(j)[:1]}
_PARENT_IDX = np.array(sk.PARENTS[1:])


def along_chain(points: list[np.ndarray], fraction: float) -> np.ndarray:
    """The point at `fraction` of the arc length of a polyline of (T, 3) tracks, per frame."""
    seg = np.stack([np.linalg.norm(b - a, axis=-1) for a, b in zip(points[:-1], points[1:])], axis=-1)
    total = seg.sum(axis=-1, keepdims=True)
    target = fraction * total
    before = np.concatenate([np.zeros_like(total), np.cumsum(seg, axis=-1)[:, :-1]], axis=-1)
    k = np.clip((target >= before).sum(axis=-1) - 1, 0, len(seg[0]) - 1)
    rows = np.arange(len(k))
    a = np.stack(points[:-1], axis=1)[rows, k]
    b = np.stack(points[1:], axis=1)[rows, k]
    u = (target[:, 0] - before[rows, k]) / np.where(seg[rows, k] > 1e-12, seg[rows, k], 1.0)
    return a + u[:, None] * (b - a)


class RetargetError(ValueError):
    pass


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]
    return v / np.where(n > 1e-12, n, 1.0)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis; np.cross costs ~50 us a call on these small arrays (profiled)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Orthonormal frames (..., 3, 3) whose columns are primary, secondary (made orthogonal to
    primary) and their cross product."""
    e1 = _unit(primary)
    s = secondary - np.einsum("...i,...i->...", secondary, e1)[..., None] * e1
    e2 = _unit(s)
    e3 = _cross(e1, e2)
    return np.stack([e1, e2, e3], axis=-1)


def align_pairs(src_primary, src_secondary, rest_primary, rest_secondary) -> np.ndarray:
    """World rotation R (T, 3, 3) with R @ rest_primary || src_primary and the secondaries as
    close as that allows."""
    f_src = _frame(src_primary, src_secondary)
    f_rest = _frame(np.asarray(rest_primary, dtype=np.float64), np.asarray(rest_secondary, dtype=np.float64))
    return f_src @ np.swapaxes(f_rest, -1, -2)  # rest frames broadcast over the frames


def complete_points(points: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Fill the optional points that can be derived from the required ones."""
    missing = [n for n in REQUIRED if n not in points]
    if missing:
        raise RetargetError(f"missing body points: {', '.join(missing)}")
    p = dict(points)
    hips, neck = p["Hips"], p["Neck"]
    p.setdefault("Spine", hips + SPINE_FRACTION * (neck - hips))
    p.setdefault("Chest", hips + CHEST_FRACTION * (neck - hips))
    for side in ("Left", "Right"):
        # The canonical sternoclavicular joint sits 0.02 H below the neck base.
        p.setdefault(side + "Shoulder", neck + 0.17 * (p["Chest"] - neck))
    return p


# The canonical foot: ankle -> ball 20 degrees below horizontal when flat.  Sources place these
# points differently (Bandai-Namco's ball sits 40 degrees below its ankle, CMU's and Xia's 13,
# Mixamo's 30, measured over the shared files), so copying the direction alone would stand a
# Bandai foot on its toes: the foot is solved relative to the source's own flat pitch instead.
CANONICAL_FOOT_PITCH = float(np.arctan2(-_REST_DIR[sk.INDEX["LeftFoot"]][1], _REST_DIR[sk.INDEX["LeftFoot"]][2]))
FOOT_PITCH_RANGE = (0.0, np.radians(60.0))  # outside it a "flat" estimate is not a standing foot
FLAT_QUANTILE = 0.1


def pitch_below_level(ankle: np.ndarray, ball: np.ndarray, up: np.ndarray = Y) -> np.ndarray:
    """Radians the ankle -> ball direction points below horizontal (`up`: unit, Y by default)."""
    v = ball - ankle
    return np.arcsin(np.clip(-(v @ up) / np.maximum(np.linalg.norm(v, axis=-1), 1e-12), -1.0, 1.0))


def flat_foot_pitch(points: dict[str, np.ndarray]) -> float | None:
    """The source's flat-foot pitch, estimated from a take: per side, the median pitch over the
    frames where that ankle is lowest (its lowest 10%: a planted foot in any take that stands or
    steps), averaged over the sides.  None without toe points or when the estimate is outside
    FOOT_PITCH_RANGE (a take that never stands, say)."""
    found = []
    for side in ("Left", "Right"):
        ankle, ball = points.get(side + "Foot"), points.get(side + "ToeBase")
        if ankle is None or ball is None:
            continue
        pitch = pitch_below_level(ankle, ball)
        h = ankle[:, 1]
        ok = np.isfinite(h) & np.isfinite(pitch)
        if ok.sum() < 2:
            continue
        low = ok & (h <= np.quantile(h[ok], FLAT_QUANTILE))
        found.append(float(np.median(pitch[low])))
    if not found:
        return None
    est = float(np.mean(found))
    return est if FOOT_PITCH_RANGE[0] <= est <= FOOT_PITCH_RANGE[1] else None


def solve(points: dict[str, np.ndarray], foot_pitch: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Body points -> (local rotations (T, 21, 4) w-x-y-z, hips positions (T, 3)).

    Positions are left in the source's metres; scaling and normalisation come later.
    `foot_pitch`: the source's flat-foot pitch (see CANONICAL_FOOT_PITCH); the canonical foot
    is flat where the source's foot points that far down.  None: the directions are copied.
    The joints' world rotations are solved in three batches (one `align_pairs` call each): a joint
    whose twist reference is carried by its parent's rotation waits for the batch that solves
    the parent.  One call per joint cost ~1.5 ms a take in numpy call overhead (profiled)."""
    p = complete_points(points)
    T = len(p["Hips"])
    g = np.zeros((T, sk.N_JOINTS, 3, 3))
    I = sk.INDEX  # noqa: E741  (joint index table)
    rest_dir = _REST_DIR

    lat_hips = p["LeftUpLeg"] - p["RightUpLeg"]
    # The chest's lateral axis: the line between the clavicles' sternal ends when the source has
    # them apart (rigid with the chest, unlike the arms, which shrug), else the shoulder joints.
    clav = p["LeftShoulder"] - p["RightShoulder"]
    apart = np.linalg.norm(clav, axis=-1, keepdims=True) > 0.03
    lat_sh = np.where(apart, _unit(clav), _unit(p["LeftArm"] - p["RightArm"]))
    up_torso = p["Neck"] - p["Chest"]
    fwd_chest = _cross(_unit(lat_sh), _unit(up_torso))
    fwd_pelvis = _cross(_unit(lat_hips), _unit(p["Spine"] - p["Hips"]))

    batch: list[tuple] = []

    def put(j, primary, rest_primary, secondary, rest_secondary):
        batch.append((j, primary, rest_primary, secondary, rest_secondary))

    def solve_batch():
        js = [b[0] for b in batch]
        src_p = np.stack([np.broadcast_to(b[1], (T, 3)) for b in batch], axis=1)
        src_s = np.stack([np.broadcast_to(b[3], (T, 3)) for b in batch], axis=1)
        rest_p = np.array([b[2] for b in batch], dtype=np.float64)
        rest_s = np.array([b[4] for b in batch], dtype=np.float64)
        g[:, js] = align_pairs(src_p, src_s, rest_p, rest_s)
        batch.clear()

    def inherited(j, rest_secondary):
        """The rest secondary carried by the parent's rotation: zero local twist."""
        return g[:, sk.PARENTS[j]] @ rest_secondary

    sides = [
        (side, sgn, {n: I[side + n] for n in ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot", "ToeBase")})
        for side, sgn in (("Left", 1.0), ("Right", -1.0))
    ]
    head_dir = p["HeadTop"] - p["Head"] if "HeadTop" in p else p["Head"] - p["Neck"]
    # the source's flat foot direction stands for the canonical rest foot (both in the sagittal plane)
    foot_rest = (
        rest_dir[I["LeftFoot"]] if foot_pitch is None else np.array([0.0, -np.sin(foot_pitch), np.cos(foot_pitch)])
    )

    # Batch 1: the torso, the clavicles (twist from the torso's up) and a head with a front marker.
    put(I["Hips"], p["Spine"] - p["Hips"], Y, lat_hips, X)
    put(I["Spine"], p["Chest"] - p["Spine"], Y, _unit(lat_hips) + lat_sh, X)
    put(I["Chest"], p["Neck"] - p["Chest"], Y, lat_sh, X)
    put(I["Neck"], p["Head"] - p["Neck"], Y, lat_sh, X)
    if "HeadFront" in p:
        put(I["Head"], head_dir, Y, p["HeadFront"] - p["Head"], Z)
    for side, _, j in sides:
        put(j["Shoulder"], p[side + "Arm"] - p[side + "Shoulder"], rest_dir[j["Shoulder"]], up_torso, Y)
    solve_batch()

    # Batch 2: arms and legs (their hinges lean on the clavicle's / pelvis' rotation).
    if "HeadFront" not in p:
        put(I["Head"], head_dir, Y, inherited(I["Head"], X), X)
    hand_dirs = {}
    for side, sgn, j in sides:
        # Arm: upper arm and forearm share the elbow hinge.
        upper = _unit(p[side + "ForeArm"] - p[side + "Arm"])
        fore = _unit(p[side + "Hand"] - p[side + "ForeArm"])
        # Rest hinge: a palms-down T-pose elbow flexes forward, axis -Y on the left, +Y on the right.
        hinge_rest = -sgn * Y
        hinge = _cross(upper, fore) + 0.3 * _cross(upper, fwd_chest) + 0.01 * inherited(j["Arm"], hinge_rest)
        put(j["Arm"], upper, rest_dir[j["Arm"]], hinge, hinge_rest)
        put(j["ForeArm"], fore, rest_dir[j["ForeArm"]], hinge, hinge_rest)
        hand_dir = p[side + "HandEnd"] - p[side + "Hand"] if side + "HandEnd" in p else fore
        if side + "HandUp" in p:
            put(j["Hand"], hand_dir, sgn * X, p[side + "HandUp"] - p[side + "Hand"], Y)

        # Leg: thigh and shin share the knee hinge (+X at rest: the knee flexes backwards).
        thigh = _unit(p[side + "Leg"] - p[side + "UpLeg"])
        shin = _unit(p[side + "Foot"] - p[side + "Leg"])
        toe = side + "ToeBase"
        if toe in p:
            foot_fwd = p[toe] - p[side + "Foot"]
            foot_fwd = _unit(foot_fwd - np.sum(foot_fwd * shin, axis=-1, keepdims=True) * shin)
            leg_fwd = _unit(foot_fwd + 0.5 * fwd_pelvis)
        else:
            leg_fwd = fwd_pelvis
        knee_rest = X
        knee = _cross(thigh, shin) + 0.3 * _cross(leg_fwd, thigh) + 0.01 * inherited(j["UpLeg"], knee_rest)
        put(j["UpLeg"], thigh, rest_dir[j["UpLeg"]], knee, knee_rest)
        put(j["Leg"], shin, rest_dir[j["Leg"]], knee, knee_rest)
        if toe in p:
            put(j["Foot"], p[toe] - p[side + "Foot"], foot_rest, knee, knee_rest)
        hand_dirs[side] = hand_dir
    solve_batch()

    # Batch 3: what twists with its parent (hands without a back-of-hand marker, toes with ends).
    for side, sgn, j in sides:
        if side + "HandUp" not in p:
            put(j["Hand"], hand_dirs[side], sgn * X, inherited(j["Hand"], -sgn * Y), -sgn * Y)
        if side + "ToeBase" in p and side + "ToeEnd" in p:
            put(
                j["ToeBase"],
                p[side + "ToeEnd"] - p[side + "ToeBase"],
                sk.END_SITES[j["ToeBase"]],
                inherited(j["ToeBase"], X),
                X,
            )
    if batch:
        solve_batch()
    for side, _, j in sides:
        if side + "ToeBase" in p:
            if side + "ToeEnd" not in p:
                g[:, j["ToeBase"]] = g[:, j["Foot"]]
        else:
            # No toes: keep the ankle at its rest angle to the shin, twisting with the knee.
            g[:, j["Foot"]] = g[:, j["Leg"]]
            g[:, j["ToeBase"]] = g[:, j["Leg"]]

    local = np.empty_like(g)
    local[:, 0] = g[:, 0]
    local[:, 1:] = np.swapaxes(g[:, _PARENT_IDX], -1, -2) @ g[:, 1:]
    # frames where a point is missing give NaN frames: identity there (no rotation is known)
    local[~np.isfinite(local).all(axis=(-2, -1))] = np.eye(3)
    q = quat.from_matrix(local, orthonormal=True)  # frames from cross products
    bad = ~np.isfinite(q).all(axis=-1)
    if bad.any():
        q[bad] = (1.0, 0.0, 0.0, 0.0)
    return quat.make_continuous(q), np.asarray(p["Hips"], dtype=np.float64)


def leg_length(points: dict[str, np.ndarray]) -> float:
    """Median hip-to-ankle length (metres) over frames and both legs."""
    lengths = []
    for side in ("Left", "Right"):
        thigh = np.linalg.norm(points[side + "Leg"] - points[side + "UpLeg"], axis=-1)
        shin = np.linalg.norm(points[side + "Foot"] - points[side + "Leg"], axis=-1)
        lengths.append(thigh + shin)
    v = np.concatenate(lengths)
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise RetargetError("no frame has both legs")
    return float(np.median(v))


CANONICAL_LEG = float(
    np.linalg.norm(sk.OFFSETS[sk.INDEX["LeftLeg"]]) + np.linalg.norm(sk.OFFSETS[sk.INDEX["LeftFoot"]])
)
