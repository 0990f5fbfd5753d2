"""The BVH adapter: a BVH file (`animgan.formats.bvh`) -> one take of body points for
retargeting.  Units, up axis and the rig's mapping onto the body points (`animgan.ops.rigmap`);
labels come from `animgan.adapters.labels` (sidecars, CMU tables, collection name rules)."""

from __future__ import annotations

import functools
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.adapters.base import Adapter, AdapterError, Source, load_joint_map, read_source, register
from animgan.adapters.labels import label_files, labels_for, provenance
from animgan.core.motion import Take
from animgan.core.units import RIG_UNITS, detect_unit
from animgan.formats.bvh import Bvh, BvhFormatError, parse
from animgan.ops import rigmap
from animgan.ops.bvh_kinematics import FK_CHUNK_FRAMES, forward
from animgan.ops.retarget import CANONICAL_LEG, CHEST_FRACTION, FOOT_PITCH_RANGE, SPINE_FRACTION, pitch_below_level

MAX_COORD_M = 1.0e4  # a joint 10 km from the origin is corrupt data (as markersets)


def read(path: str | Path) -> Bvh:
    """Read a BVH file (size-checked, decoded); errors are AdapterErrors naming the file."""
    return parse_source(read_source(path))


def parse_source(src: Source) -> Bvh:
    try:
        return parse(src.text())
    except BvhFormatError as e:
        raise AdapterError(src.path, f"BVH: {e}") from None


# ------------------------------------------------------------------------------------- adapter
def detect_up(positions: np.ndarray, rmap: rigmap.RigMap) -> np.ndarray:
    """A proper rotation (3x3) taking the rig's up axis to +Y, from head-above-feet over frames."""
    n = rmap.nodes
    feet = 0.5 * (positions[:, n["LeftFoot"]] + positions[:, n["RightFoot"]])
    v = np.mean(positions[:, n["Head"]] - feet, axis=0)
    axis = int(np.argmax(np.abs(v)))
    sign = float(np.sign(v[axis])) or 1.0
    up = np.zeros(3)
    up[axis] = sign
    if axis == 1 and sign > 0:
        return np.eye(3)
    # the rotation of least angle taking `up` to +Y (180 degrees about X when up is -Y)
    if axis == 1:
        return np.diag([1.0, -1.0, -1.0])
    r, _ = Rotation.align_vectors([[0.0, 1.0, 0.0]], [up])
    return r.as_matrix()


def _check_humanoid(pts: dict[str, np.ndarray], proportions: dict[str, float], path) -> None:
    """Refuse quadrupeds and the like.  A body is refused when its trunk is horizontal most of the
    time (median over frames > 50 degrees from the legs' up direction) AND its proportions are not
    human (trunk or arm as long as 0.8 leg: humans are 0.5-0.67 and 0.55-0.67 in the shared data,
    the Truebones elephant 0.93 and 0.86), or when both hands stay at foot level.  A hunched or
    crawling person has human proportions and passes."""
    feet = 0.5 * (pts["LeftFoot"] + pts["RightFoot"])
    legs_up = pts["Hips"] - feet
    trunk = pts["Neck"] - pts["Hips"]
    cos = np.sum(legs_up * trunk, axis=1) / (np.linalg.norm(legs_up, axis=1) * np.linalg.norm(trunk, axis=1) + 1e-12)
    angle = float(np.degrees(np.arccos(np.clip(np.median(cos), -1, 1))))
    long_limbs = max(proportions["trunk_to_leg"], proportions["arm_to_leg"]) >= 0.8
    if angle > 50 and long_limbs:
        raise AdapterError(
            path,
            f"not a humanoid: the trunk is {angle:.0f} degrees from the legs' up direction "
            f"(a horizontal body) and its proportions are not human (trunk/leg "
            f"{proportions['trunk_to_leg']:.2f}, arm/leg {proportions['arm_to_leg']:.2f})",
        )
    hands = 0.5 * (pts["LeftHand"][:, 1] + pts["RightHand"][:, 1])
    leg = np.median(np.linalg.norm(legs_up, axis=1))
    if np.mean(hands - feet[:, 1] < 0.15 * leg) > 0.8 and long_limbs:
        raise AdapterError(path, "not a humanoid: both hands stay at foot level (walks on four limbs)")


def rest_proportions(rig: rigmap.Rig, rmap: rigmap.RigMap) -> dict[str, float]:
    """Trunk (spine chain) and arm length relative to leg length, in the rest pose."""
    rest = rig.rest_positions()
    n = rmap.nodes

    def length(*names):
        return sum(np.linalg.norm(rest[n[b]] - rest[n[a]]) for a, b in zip(names[:-1], names[1:]))

    leg = 0.5 * (length("LeftUpLeg", "LeftLeg", "LeftFoot") + length("RightUpLeg", "RightLeg", "RightFoot"))
    arm = 0.5 * (length("LeftArm", "LeftForeArm", "LeftHand") + length("RightArm", "RightForeArm", "RightHand"))
    chain = rmap.spine_chain or [n["Hips"], n["Neck"]]
    trunk = float(sum(np.linalg.norm(rest[b] - rest[a]) for a, b in zip(chain[:-1], chain[1:])))
    leg = max(leg, 1e-12)
    return {"trunk_to_leg": trunk / leg, "arm_to_leg": float(arm / leg)}


def load_user_map(path: str | Path | None) -> dict[str, str] | None:
    if path is None:
        return None
    try:
        return load_joint_map(path)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def _to_metres(pos: np.ndarray, R: np.ndarray, scale: float, path) -> np.ndarray:
    """(F, U, 3) file positions -> metres, Y up, refusing corrupt coordinates.  A chunk of frames
    at a time, so the product's temporaries are not take-sized (values as one whole pass)."""
    out = np.empty(pos.shape)
    for a in range(0, len(pos), FK_CHUNK_FRAMES):
        b = min(a + FK_CHUNK_FRAMES, len(pos))
        out[a:b] = np.einsum("ij,fnj->fni", R, pos[a:b, np.arange(pos.shape[1])]) * scale
        ok = np.abs(out[a:b]) <= MAX_COORD_M
        if not ok.all():  # NaN fails too; corrupt numbers would overflow later
            f = a + int(np.argwhere(~ok)[0, 0])
            raise AdapterError(path, f"frame {f}: a joint lies over {MAX_COORD_M:g} m from the origin (corrupt data)")
    return out


def body_points(
    bvh: Bvh, path, unit: str | None = None, user_map: dict[str, str] | None = None, up: str | None = None
) -> tuple[dict[str, np.ndarray], dict]:
    """World positions (metres, Y up) of the canonical body points, plus what was detected."""
    try:
        rig = analyse_rig(bvh, user_map)
    except rigmap.RigError as e:
        raise AdapterError(path, str(e)) from None
    rmap, used = rig.rmap, list(rig.used)
    # Only the used nodes, as columns 0..U-1 (`col`): a (frames, all nodes) array per quantity
    # cost the file size several times over.  Layouts match world()'s, so results are the same.
    col = {node: k for k, node in enumerate(used)}
    n = {name: col[i] for name, i in rmap.nodes.items()}
    oriented = [rmap.nodes[j] for j in ("Head", "LeftHand", "RightHand")] if rig.forward is not None else []
    pos_nm, rot_nm = forward(bvh, used, oriented)
    pos = pos_nm.transpose(1, 0, 2)  # (F, U, 3)
    if up is None:
        R = detect_up(pos, rigmap.RigMap(n))
        up_axis = {0: "x", 1: "y", 2: "z"}[int(np.argmax(np.abs(R.T @ [0, 1, 0])))]
    else:
        R = {"y": np.eye(3), "z": Rotation.from_euler("x", -90, degrees=True).as_matrix()}[up.lower()]
        up_axis = up.lower()
    leg = np.median(
        np.linalg.norm(pos[:, n["LeftLeg"]] - pos[:, n["LeftUpLeg"]], axis=1)
        + np.linalg.norm(pos[:, n["LeftFoot"]] - pos[:, n["LeftLeg"]], axis=1)
    )
    if not leg > 0:
        raise AdapterError(path, "legs have zero length")
    unit = unit or detect_unit(leg, RIG_UNITS)
    scale = RIG_UNITS[unit]
    P = _to_metres(pos, R, scale, path)
    del pos, pos_nm
    pts = {name: P[:, k] for name, k in n.items()}
    chain = [col[i] for i in rmap.spine_chain]
    if len(chain) >= 3:
        # the canonical Spine and Chest sit at these fractions of the hips -> neck chain
        rest = rig.rest[used]
        pts["Spine"] = rigmap.interpolate_chain(P, chain, rest, SPINE_FRACTION)
        pts["Chest"] = rigmap.interpolate_chain(P, chain, rest, CHEST_FRACTION)
    # Virtual markers from joint orientations: the rest pose's forward carried by the head, and
    # up carried by each hand, so head yaw and hand roll survive (rest pose assumed upright).
    if rig.forward is not None:
        grot = rot_nm.transpose(1, 0, 2, 3)  # (F, 3, 3, 3): head, left hand, right hand
        markers = (
            ("Head", "HeadFront", rig.forward),
            ("LeftHand", "LeftHandUp", rig.up),
            ("RightHand", "RightHandUp", rig.up),
        )
        for k, (joint, point, local) in enumerate(markers):
            # with every channel at zero a BVH joint's world rotation is the identity, so the rest
            # direction is also the direction in the joint's own frame
            pts[point] = P[:, n[joint]] + 0.1 * np.einsum("ij,fjk,k->fi", R, grot[:, k], local)
    props = rig.proportions
    _check_humanoid(pts, props, path)
    info = {
        "unit": unit,
        "up_axis": up_axis,
        "mapping": rmap.method,
        **{k: round(v, 3) for k, v in props.items()},
        "source_leg_m": float(leg * scale),
        "root_scale": float(CANONICAL_LEG / (leg * scale)),
        "joints": {k: bvh.names[v] for k, v in rmap.nodes.items()},
    }
    return pts, info


@dataclass(frozen=True)
class RigAnalysis:
    """What every take on one rig needs from it, worked out once per rig (a corpus shares one):
    the mapping, the nodes forward kinematics must reach, and rest-pose measures.  Shared
    between takes through a cache, so nothing here is edited after it is made."""

    rmap: rigmap.RigMap
    used: tuple[int, ...]  # mapped nodes and the spine chain, sorted
    rest: np.ndarray  # (N, 3) rest positions, read-only
    proportions: dict[str, float]
    up: np.ndarray  # rest-pose up (feet -> head), unit
    forward: np.ndarray | None  # rest-pose facing direction, unit; None if undefined
    foot_pitch: float | None  # Take.foot_pitch from a standing rest pose, else None


def analyse_rig(bvh: Bvh, user_map: dict[str, str] | None = None) -> RigAnalysis:
    """The rig analysis of a parsed file (raises rigmap.RigError for a rig that does not map).
    Mapping, rest pose and proportions cost 0.3 ms a take, repeated for every take of a
    corpus (measured)."""
    return _analyse(
        tuple(bvh.names),
        tuple(bvh.parents),
        bvh.offsets.astype(np.float64).tobytes(),
        tuple(bvh.is_end),
        tuple(sorted(user_map.items())) if user_map else None,
    )


@functools.lru_cache(maxsize=64)
def _analyse(names, parents, offsets: bytes, is_end, user_map) -> RigAnalysis:
    rig = rigmap.Rig(names, parents, np.frombuffer(offsets, dtype=np.float64).reshape(-1, 3), is_end)
    rmap = rigmap.map_rig(rig, dict(user_map) if user_map else None)
    rest = rig.rest_positions()
    rest.setflags(write=False)
    up = _rest_up(rest, rmap.nodes)
    return RigAnalysis(
        rmap,
        tuple(sorted({*rmap.nodes.values(), *rmap.spine_chain})),
        rest,
        rest_proportions(rig, rmap),
        up,
        _rest_forward(rest, rmap.nodes),
        _rest_foot_pitch(rest, rmap.nodes, up),
    )


def _rest_foot_pitch(rest: np.ndarray, n: dict[str, int], up: np.ndarray) -> float | None:
    """The rest pose's flat-foot pitch, when the rest pose stands: both legs within 30 degrees of
    straight down and both feet pointing down by a pitch a standing foot has.  Bandai-Namco's rest
    pose points the feet up (-89 degrees), so its takes are measured instead (retarget)."""
    pitches = []
    for side in ("Left", "Right"):
        if side + "ToeBase" not in n:
            return None
        leg = rest[n[side + "Foot"]] - rest[n[side + "UpLeg"]]
        if np.dot(leg, up) > -np.cos(np.radians(30.0)) * np.linalg.norm(leg):  # CMU: 20, splayed
            return None
        pitches.append(float(pitch_below_level(rest[n[side + "Foot"]], rest[n[side + "ToeBase"]], up)))
    lo, hi = FOOT_PITCH_RANGE
    return float(np.mean(pitches)) if all(lo <= x <= hi for x in pitches) else None


def _rest_up(rest: np.ndarray, n: dict[str, int]) -> np.ndarray:
    v = rest[n["Head"]] - 0.5 * (rest[n["LeftFoot"]] + rest[n["RightFoot"]])
    return v / (np.linalg.norm(v) + 1e-12)


def _rest_forward(rest: np.ndarray, n: dict[str, int]) -> np.ndarray | None:
    """Forward in the rest pose: up x (left hip - right hip), i.e. the way the rig faces."""
    up = _rest_up(rest, n)
    lat = rest[n["LeftUpLeg"]] - rest[n["RightUpLeg"]]
    f = np.cross(lat, up)
    nf = np.linalg.norm(f)
    return f / nf if nf > 1e-9 else None


def read_takes(
    path: str | Path, unit: str | None = None, joint_map: str | Path | None = None, up: str | None = None, **_: object
) -> Iterator[Take]:
    """The adapter entry point: one BVH file -> one take of body points."""
    path = Path(path)
    src = read_source(path)
    bvh, sha = parse_source(src), src.sha256
    del src
    try:
        user_map = load_user_map(joint_map)
    except (ValueError, OSError) as e:
        raise AdapterError(path, f"joint mapping: {e}") from None
    pts, info = body_points(bvh, path, unit=unit, user_map=user_map, up=up)
    pitch = analyse_rig(bvh, user_map).foot_pitch  # cached by body_points: no second analysis
    info["rest_foot_pitch_deg"] = None if pitch is None else round(float(np.degrees(pitch)), 1)
    n_frames, frame_time = bvh.n_frames, bvh.frame_time
    del bvh  # the source-rate motion is not needed past here: free it while the take is retargeted
    lab = labels_for(path)
    fps = 1.0 / frame_time
    prov = provenance("bvh", path, sha, lab, {**info, "source_frames": n_frames})
    warnings_ = list(lab["warnings"])  # a sidecar that could not be used
    if fps < 5.0:
        warnings_.append(
            f"{path}: Frame Time {frame_time:g} s is slower than 5 fps; the take is "
            "upsampled (check the exporter's frame time)"
        )
    yield Take(
        points=pts,
        times=np.arange(n_frames) * frame_time,
        source_fps=fps,
        provenance=prov,
        warnings=warnings_,
        foot_pitch=pitch,
    )


ADAPTER = register(Adapter(name="bvh", extensions=(".bvh",), read=read_takes, companions=label_files))
