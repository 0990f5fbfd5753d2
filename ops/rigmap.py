"""Map any humanoid rig onto the canonical body points, by joint names with a topology fallback.

Names first: CMU, Mixamo (with or without a `mixamorig:` namespace), Bandai `UpperArm_L`,
3ds Max Biped `Bip01 L Thigh`, `L_`/`_L`/`.L`/`Left` side markers, and the clavicle/collar/shoulder
ambiguity, which is settled by the chain rather than the name (the joint above the upper arm is the
clavicle only when it is not on the spine).  When names do not identify the end effectors, the
topology fallback finds two legs and two arms as chains from the root and the spine to the head,
using the rest pose.  A user mapping (canonical point -> rig joint name) overrides both.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field

import numpy as np


class RigError(ValueError):
    pass


@dataclass(frozen=True)
class Rig:
    """A rig's hierarchy: node names, parent indices and rest offsets (end sites included)."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray  # (N, 3)
    is_end: tuple[bool, ...]

    @classmethod
    def of(cls, hierarchy) -> Rig:
        """The rig of a hierarchy record with names, parents, offsets and is_end (a BVH file's
        `animgan.formats.bvh.Bvh`)."""
        return cls(tuple(hierarchy.names), tuple(hierarchy.parents), hierarchy.offsets, tuple(hierarchy.is_end))

    def children(self, i: int) -> list[int]:
        return [c for c, p in enumerate(self.parents) if p == i]

    def ancestors(self, i: int) -> list[int]:
        out = []
        while self.parents[i] >= 0:
            i = self.parents[i]
            out.append(i)
        return out

    def depth(self, i: int) -> int:
        return len(self.ancestors(i))

    def rest_positions(self) -> np.ndarray:
        pos = np.zeros((len(self.names), 3))
        for i, p in enumerate(self.parents):
            pos[i] = self.offsets[i] + (pos[p] if p >= 0 else 0.0)
        return pos


@dataclass
class RigMap:
    """Canonical body point -> rig node index; `chain` is the spine from hips to neck."""

    nodes: dict[str, int]
    spine_chain: list[int] = field(default_factory=list)
    method: str = "names"


_FINGER = {
    "thumb",
    "index",
    "middle",
    "ring",
    "pinky",
    "pinkie",
    "little",
    "finger",
    "fingers",
    "fingerbase",
    "end",
    "tip",
    "site",
    "top",
    "nub",
    "carpal",
    "metacarpal",
}
_SIDE = {"left": "Left", "l": "Left", "lf": "Left", "right": "Right", "r": "Right", "rt": "Right"}


@functools.lru_cache(maxsize=8192)
def tokens(name: str) -> tuple[str, ...]:
    """Split a joint name into lower-case words: 'mixamorig:LeftUpLeg' -> ('left', 'up', 'leg')."""
    name = name.split(":")[-1].split("|")[-1]
    name = re.sub(r"([a-z0-9])([A-Z])", r"\1 \2", name)
    name = re.sub(r"([A-Z]+)([A-Z][a-z])", r"\1 \2", name)
    name = re.sub(r"([A-Za-z])(\d)", r"\1 \2", name)
    return tuple(t for t in re.split(r"[^a-z0-9]+", name.lower()) if t)


def side_of(name: str) -> str | None:
    toks = tokens(name)
    for t in toks:
        if t in _SIDE:
            return _SIDE[t]
    low = name.split(":")[-1].lower()
    if low.endswith((".l", "_l")) or low.startswith(("l_", "l.")):
        return "Left"
    if low.endswith((".r", "_r")) or low.startswith(("r_", "r.")):
        return "Right"
    return None


def _words(name: str) -> set[str]:
    ws = {t for t in tokens(name) if t not in _SIDE and not t.isdigit() and t not in {"bip", "mixamorig"}}
    joined = "".join(sorted(ws))
    return ws | {joined}


def _is(name: str, part: str) -> bool:
    w = _words(name)
    if part == "hand":
        return bool(w & {"hand", "wrist"}) and not (w & _FINGER)
    if part == "foot":
        return bool(w & {"foot", "ankle"}) and not (w & ({"toe", "toes", "fore", "ball", "heel"} | _FINGER))
    if part == "head":
        return "head" in w and not (w & {"top", "end", "site", "nub", "tip"})
    if part == "neck":
        return "neck" in w
    if part == "twist":
        return bool(w & {"twist", "roll"})
    if part == "thumb":
        return "thumb" in w
    if part == "middle":
        return "middle" in w
    raise KeyError(part)


def _shallowest(rig: Rig, cands: list[int]) -> int | None:
    return min(cands, key=lambda i: (rig.depth(i), i)) if cands else None


def _step_up(rig: Rig, i: int, rest: np.ndarray, scale: float) -> int:
    """The parent of i, skipping twist/roll helpers and joints that coincide with i."""
    p = rig.parents[i]
    while (
        p >= 0
        and rig.parents[p] >= 0
        and (_is(rig.names[p], "twist") or np.linalg.norm(rest[i] - rest[p]) < 0.02 * scale)
    ):
        p = rig.parents[p]
    return p


def _first_child(rig: Rig, i: int, rest: np.ndarray, scale: float, prefer=None) -> int | None:
    kids = [c for c in rig.children(i) if np.linalg.norm(rest[c] - rest[i]) > 0.01 * scale]
    if not kids:
        return None
    if prefer:
        for c in kids:
            if prefer(rig.names[c]):
                return c
    non_thumb = [c for c in kids if not _is(rig.names[c], "thumb")]
    return (non_thumb or kids)[0]


def _complete(rig: Rig, ends: dict[str, int], rest: np.ndarray, method: str) -> RigMap:
    """From the end effectors (Head, LeftHand, RightHand, LeftFoot, RightFoot), walk the chains."""
    scale = max(np.ptp(rest, axis=0).max(), 1e-9)
    n: dict[str, int] = {}
    head = ends["Head"]
    neck = next((a for a in rig.ancestors(head) if _is(rig.names[a], "neck")), None)
    if neck is None or ends.get("Neck") is not None:
        neck = ends.get("Neck", _step_up(rig, head, rest, scale))
    # deepest neck joint closest to the chest: the first "neck" ancestor from the root side
    necks = [a for a in rig.ancestors(head) if _is(rig.names[a], "neck")]
    if necks and "Neck" not in ends:
        neck = necks[-1]
    n["Head"], n["Neck"] = head, neck
    top = _first_child(rig, head, rest, scale)
    if top is not None:
        n["HeadTop"] = top
    spine_nodes = set(rig.ancestors(neck)) | {neck}
    for side in ("Left", "Right"):
        hand = ends[side + "Hand"]
        fore = _step_up(rig, hand, rest, scale)
        arm = _step_up(rig, fore, rest, scale)
        n[side + "Hand"], n[side + "ForeArm"], n[side + "Arm"] = hand, fore, arm
        clav = rig.parents[arm]
        if clav >= 0 and clav not in spine_nodes:
            n[side + "Shoulder"] = clav
        end = _first_child(rig, hand, rest, scale, prefer=lambda s: _is(s, "middle"))
        if end is not None:
            n[side + "HandEnd"] = end
        foot = ends[side + "Foot"]
        knee = _step_up(rig, foot, rest, scale)
        hip = _step_up(rig, knee, rest, scale)
        n[side + "Foot"], n[side + "Leg"], n[side + "UpLeg"] = foot, knee, hip
        toe = _first_child(rig, foot, rest, scale)
        if toe is not None:
            n[side + "ToeBase"] = toe
            toe_end = _first_child(rig, toe, rest, scale)
            if toe_end is not None:
                n[side + "ToeEnd"] = toe_end
    # Hips: where the two legs meet.
    la = [n["LeftUpLeg"]] + rig.ancestors(n["LeftUpLeg"])
    ra = set([n["RightUpLeg"]] + rig.ancestors(n["RightUpLeg"]))
    hips = next((a for a in la if a in ra), 0)
    n["Hips"] = ends.get("Hips", hips)
    chain = [neck] + [a for a in rig.ancestors(neck)]
    if n["Hips"] in chain:
        chain = chain[: chain.index(n["Hips"]) + 1]
    chain = chain[::-1]
    _check_distinct(rig, n)
    return RigMap(nodes=n, spine_chain=chain, method=method)


def _check_distinct(rig: Rig, n: dict[str, int]) -> None:
    core = ["Hips", "Neck", "Head"] + [
        s + p for s in ("Left", "Right") for p in ("Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot")
    ]
    seen: dict[int, str] = {}
    for k in core:
        i = n[k]
        if i in seen:
            raise RigError(f"rig joint {rig.names[i]!r} would be both {seen[i]} and {k}")
        seen[i] = k


def map_by_names(rig: Rig) -> RigMap:
    idx = range(len(rig.names))
    ends: dict[str, int] = {}
    joints = [i for i in idx if not rig.is_end[i]]
    head = _shallowest(rig, [i for i in joints if _is(rig.names[i], "head")])
    if head is None:
        raise RigError("no joint is named like a head")
    ends["Head"] = head
    for side in ("Left", "Right"):
        on_side = [i for i in joints if side_of(rig.names[i]) == side]
        for part in ("Hand", "Foot"):
            j = _shallowest(rig, [i for i in on_side if _is(rig.names[i], part.lower())])
            if j is None:
                raise RigError(f"no joint is named like a {side.lower()} {part.lower()}")
            ends[side + part] = j
    return _complete(rig, ends, rig.rest_positions(), "names")


def map_by_topology(rig: Rig, up_axis: int = 1) -> RigMap:
    """Two legs and two arms as chains from the root, the spine to the head (rest pose)."""
    rest = rig.rest_positions()
    leaves = [i for i in range(len(rig.names)) if not rig.children(i)]
    if len(leaves) < 5:
        raise RigError(f"only {len(leaves)} chain ends: a humanoid needs head, two hands, two feet")
    up = rest[:, up_axis]

    def branch_child(leaf):
        """The path root -> leaf."""
        return ([leaf] + rig.ancestors(leaf))[::-1]

    def lca_distance(a, b):
        """Joints from the lowest common ancestor of a and b down to a."""
        pa, pb = branch_child(a), set(branch_child(b))
        common = [x for x in pa if x in pb]
        return len(pa) - len(common)

    # Feet: the lowest leaf, then the lowest leaf on another limb (>= 3 joints apart).
    order = sorted(leaves, key=lambda i: up[i])
    feet_leaves = [order[0]]
    for leaf in order[1:]:
        if lca_distance(feet_leaves[0], leaf) >= 3:
            feet_leaves.append(leaf)
            break
    if len(feet_leaves) < 2:
        raise RigError("could not find two legs")
    feet_paths = [set(branch_child(f)) for f in feet_leaves]
    rest_leaves = [i for i in leaves if not any(i in fp for fp in feet_paths)]
    head_leaf = max(rest_leaves, key=lambda i: up[i])
    head_path = set(branch_child(head_leaf))
    arm_leaves = [i for i in rest_leaves if i != head_leaf]
    if len(arm_leaves) < 2:
        raise RigError("could not find two arms")
    centre = rest[head_leaf]
    lateral = [a for a in range(3) if a != up_axis]

    def spread(i):
        return np.linalg.norm((rest[i] - centre)[lateral])

    hand_leaves = sorted(arm_leaves, key=spread, reverse=True)
    a0 = hand_leaves[0]
    a1 = next(
        (h for h in hand_leaves[1:] if np.dot((rest[h] - centre)[lateral], (rest[a0] - centre)[lateral]) < 0), None
    )
    if a1 is None:
        raise RigError("could not find two arms on opposite sides")

    def limb(leaf, stop: set[int]):
        """Joints from the branch off `stop` to the leaf; the two longest consecutive bones."""
        path = [leaf] + rig.ancestors(leaf)
        chain = []
        for j in path:
            if j in stop:
                break
            chain.append(j)
        chain = chain[::-1]  # from the branch outwards
        lengths = [np.linalg.norm(rest[chain[k + 1]] - rest[chain[k]]) for k in range(len(chain) - 1)]
        if len(lengths) < 2:
            raise RigError("limb chain too short")
        pair = max(range(len(lengths) - 1), key=lambda k: lengths[k] + lengths[k + 1])
        return chain, pair

    trunk = head_path
    ends: dict[str, int] = {}
    for tag, leaf in (("arm0", a0), ("arm1", a1)):
        chain, k = limb(leaf, trunk)
        # The wrist is where the fingers branch; without fingers, the end of the two long bones.
        forks = [j for j in chain[2:] if len(rig.children(j)) >= 2]
        ends[tag] = forks[0] if forks else chain[k + 2]
    for tag, leaf in (("leg0", feet_leaves[0]), ("leg1", feet_leaves[1])):
        chain, k = limb(leaf, trunk)
        ends[tag] = chain[k + 2]
    scale = max(np.ptp(rest, axis=0).max(), 1e-9)
    top = head_leaf  # the top of the head: the highest leaf, or the joint it coincides with
    while rig.parents[top] >= 0 and np.linalg.norm(rest[top] - rest[rig.parents[top]]) < 0.01 * scale:
        top = rig.parents[top]
    head = _step_up(rig, top, rest, scale)
    # Left/right from the feet: forward = ankle -> toe, left = up x forward.
    fwd = np.zeros(3)
    for tag, leaf in (("leg0", feet_leaves[0]), ("leg1", feet_leaves[1])):
        fwd += rest[leaf] - rest[ends[tag]]
    fwd[up_axis] = 0.0
    upv = np.zeros(3)
    upv[up_axis] = 1.0
    left = np.cross(upv, fwd)
    if np.linalg.norm(left) < 1e-9:
        raise RigError("cannot tell left from right: feet have no forward direction")

    def is_left(i):
        return float(np.dot(rest[i] - centre, left)) > 0

    out = {"Head": head}
    for tag0, tag1, part in (("arm0", "arm1", "Hand"), ("leg0", "leg1", "Foot")):
        lt, rt = (ends[tag0], ends[tag1]) if is_left(ends[tag0]) else (ends[tag1], ends[tag0])
        out["Left" + part], out["Right" + part] = lt, rt
    return _complete(rig, out, rest, "topology")


def map_rig(rig: Rig, user_map: dict[str, str] | None = None, up_axis: int = 1) -> RigMap:
    """Names, then topology; `user_map` (canonical point -> joint name) overrides either."""
    try:
        m = map_by_names(rig)
    except RigError as first:
        try:
            m = map_by_topology(rig, up_axis)
        except RigError as second:
            if not user_map:
                raise RigError(f"not a humanoid rig: by names, {first}; by topology, {second}") from None
            m = RigMap(nodes={}, method="user")
    if user_map:
        by_name = {nm: i for i, nm in enumerate(rig.names)}
        for point, joint in user_map.items():
            if joint not in by_name:
                raise RigError(f"mapping names joint {joint!r}, which the rig does not have")
            m.nodes[point] = by_name[joint]
        m.method += "+user"
        if m.spine_chain == [] and "Hips" in m.nodes and "Neck" in m.nodes:
            m.spine_chain = ([m.nodes["Neck"]] + rig.ancestors(m.nodes["Neck"]))[::-1]
    return m


def interpolate_chain(positions: np.ndarray, chain: list[int], rest: np.ndarray, fraction: float) -> np.ndarray:
    """A point `fraction` of the way along the chain's rest arc length, per frame (T, 3)."""
    seg = np.linalg.norm(np.diff(rest[chain], axis=0), axis=1)
    total = seg.sum()
    if total <= 0 or len(chain) < 2:
        return positions[:, chain[0]]
    target = fraction * total
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    k = int(np.clip(np.searchsorted(cum, target, side="right") - 1, 0, len(seg) - 1))
    t = (target - cum[k]) / seg[k] if seg[k] > 0 else 0.0
    return positions[:, chain[k]] + t * (positions[:, chain[k + 1]] - positions[:, chain[k]])
