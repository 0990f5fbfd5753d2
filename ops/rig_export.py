"""Canonical clip -> the user's own rig: the same joint mapping as ingest, run the other way.

Each mapped rig joint gets the world rotation of its canonical joint times a fixed rest-pose
alignment B (B takes the rig's rest bone direction onto the canonical rest bone direction, with
the body's left-right line as the twist reference), so every mapped rig bone points where the
canonical bone points; the rig keeps its own rest pose, bone lengths and channel orders.  Spine
joints between the hips and the neck follow the canonical Spine or Chest by their place along the
chain; joints with no canonical counterpart (fingers, twist helpers, a prop root) keep their rest
orientation relative to their parent.  The root moves with the canonical hips, scaled by the leg
length ratio so the feet land where the canonical feet do.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.core import skeleton as sk
from animgan.formats.bvh import POSITION_CHANNELS, ROTATION_CHANNELS, Bvh
from animgan.ops import kinematics, rigmap
from animgan.ops.retarget import CANONICAL_LEG, align_pairs


def _canonical_for(rmap: rigmap.RigMap, rig: rigmap.Rig) -> dict[int, tuple[int, int]]:
    """rig node -> (canonical joint, rig node its bone points to)."""
    n = rmap.nodes
    pairs = {}
    for cj, child in ((j, sk.children(j)[0]) for j in range(sk.N_JOINTS) if sk.children(j)):
        a, b = sk.JOINTS[cj], sk.JOINTS[child]
        if a in n and b in n and n[a] != n[b]:
            pairs[n[a]] = (cj, n[b])
    for a, b in sk.END_SITE_NAMES.items():
        if a in n and b in n and n[a] not in pairs:
            pairs[n[a]] = (sk.INDEX[a], n[b])
    # spine joints between the hips and the neck: Spine below 60% of the chain, Chest above
    chain = rmap.spine_chain
    rest = rig.rest_positions()
    if len(chain) >= 3:
        seg = np.linalg.norm(np.diff(rest[chain], axis=0), axis=1)
        frac = np.concatenate([[0.0], np.cumsum(seg)]) / max(seg.sum(), 1e-12)
        for k, node in enumerate(chain[1:-1], start=1):
            if node not in pairs:
                pairs[node] = (sk.INDEX["Spine"] if frac[k] < 0.6 else sk.INDEX["Chest"], chain[k + 1])
        if chain[0] in pairs:  # the hips bone points up the chain in the rig (first joint apart)
            far = next((c for c in chain[1:] if np.linalg.norm(rest[c] - rest[chain[0]]) > 1e-6), chain[1])
            pairs[chain[0]] = (sk.INDEX["Hips"], far)
    # a bone of zero length has no direction: such a joint keeps its rest pose instead
    return {i: v for i, v in pairs.items() if np.linalg.norm(rest[v[1]] - rest[i]) > 1e-6}


def retarget_to_rig(rotations: np.ndarray, root_position: np.ndarray, template, up_to_y: np.ndarray):
    """A canonical clip on the rig of the BVH `template` (an animgan.formats.bvh.Bvh).

    `up_to_y` (3x3) takes the rig's axes to Y-up.  Returns the rig's local rotation matrices
    (T, N, 3, 3) and root translation (T, 3) in rig axes and units."""
    rig = rigmap.Rig.of(template)
    rmap = rigmap.map_rig(rig)
    C = np.asarray(up_to_y, dtype=np.float64)
    rest = rig.rest_positions() @ C.T  # rest pose in Y-up, rig units
    g_c = kinematics.global_rotations(rotations)  # (T, 21, 3, 3)
    T, N = len(rotations), len(rig.names)
    n = rmap.nodes
    # the rest pose's body axes (left, up, forward), which match canonical X, Y, Z
    left = rest[n["LeftUpLeg"]] - rest[n["RightUpLeg"]]
    left /= np.linalg.norm(left) + 1e-12
    up = rest[n["Head"]] - 0.5 * (rest[n["LeftFoot"]] + rest[n["RightFoot"]])
    up -= np.dot(up, left) * left
    up /= np.linalg.norm(up) + 1e-12
    body = np.stack([left, up, np.cross(left, up)])
    pairs = _canonical_for(rmap, rig)
    c_rest = sk.rest_positions()
    g_r = np.empty((T, N, 3, 3))
    for i in range(N):  # parents first (BVH order)
        if i in pairs:
            cj, to = pairs[i]
            kids = sk.children(cj)
            d_c = c_rest[kids[0]] - c_rest[cj] if kids else sk.END_SITES[cj]
            d_r = rest[to] - rest[i]
            # twist reference: the body axis (left, up or forward) least parallel to this bone in
            # both rest poses (a rig's rest pose need not resemble the canonical T-pose)
            ur, uc = d_r / (np.linalg.norm(d_r) + 1e-12), d_c / (np.linalg.norm(d_c) + 1e-12)
            k = int(np.argmin(np.maximum(np.abs(body @ ur), np.abs(uc))))
            b = align_pairs(d_c[None], np.eye(3)[k][None], d_r[None], body[k][None])[0]  # rig rest -> canonical rest
            g_r[:, i] = g_c[:, cj] @ b
        elif rig.parents[i] >= 0:
            g_r[:, i] = g_r[:, rig.parents[i]]  # identity local: keeps its rest pose
        else:
            g_r[:, i] = np.eye(3)
    local = np.empty_like(g_r)
    for i, p in enumerate(rig.parents):
        local[:, i] = g_r[:, i] if p < 0 else np.swapaxes(g_r[:, p], -1, -2) @ g_r[:, i]
    local = C.T @ local @ C  # back into the rig's axes
    # root: the hips follow the canonical hips, scaled to the rig's legs
    leg = np.linalg.norm(rest[n["LeftLeg"]] - rest[n["LeftUpLeg"]]) + np.linalg.norm(
        rest[n["LeftFoot"]] - rest[n["LeftLeg"]]
    )
    scale = leg / CANONICAL_LEG  # rig units per canonical metre
    hips_y = np.asarray(root_position, dtype=np.float64) * scale
    path = [n["Hips"]] + [a for a in rig.ancestors(n["Hips"])]
    # world offset from the root to the hips through the (rotating) in-between joints
    between = np.zeros((T, 3))
    for node in path[:-1]:
        parent = rig.parents[node]
        between += np.einsum("tij,j->ti", g_r[:, parent], C @ rig.offsets[node])
    root_pos = (hips_y - between) @ C  # rig axes (row vectors: x @ C = C.T x)
    return local, root_pos


def to_bvh(rotations: np.ndarray, root_position: np.ndarray, template, up_to_y: np.ndarray, fps: float = 5.0):
    """The clip as a BVH on the template's hierarchy, offsets and Euler orders."""
    import warnings

    local, root_pos = retarget_to_rig(rotations, root_position, template, up_to_y)
    T = len(rotations)
    cols: list[np.ndarray] = []
    channels: list[list[str]] = []
    for i, chs in enumerate(template.channels):
        if template.is_end[i]:
            channels.append([])
            continue
        rot_ch = [c for c in chs if c in ROTATION_CHANNELS] or ["zrotation", "xrotation", "yrotation"]
        order = "".join(ROTATION_CHANNELS[c] for c in rot_ch)
        is_root = template.parents[i] < 0
        pos_ch = ["xposition", "yposition", "zposition"] if is_root or any(c in POSITION_CHANNELS for c in chs) else []
        channels.append(pos_ch + rot_ch)
        if pos_ch:
            cols.append(root_pos if is_root else np.broadcast_to(template.offsets[i], (T, 3)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # gimbal lock still gives a valid decomposition
            cols.append(Rotation.from_matrix(local[:, i]).as_euler(order, degrees=True))
    offsets = template.offsets.copy()
    offsets[np.asarray(template.parents) < 0] = 0.0  # root channels carry the absolute position
    return Bvh(
        list(template.names),
        list(template.parents),
        offsets,
        channels,
        list(template.is_end),
        1.0 / fps,
        np.concatenate(cols, axis=1),
    )
