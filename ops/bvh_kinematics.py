"""Forward kinematics of a BVH record (`animgan.formats.bvh.Bvh`): Euler channels to rotation
matrices, local transforms, world positions and rotations, vectorised over frames.

Translation channels on a joint replace its OFFSET when their values sit at the offset (Bandai,
Blender with all channels), and add to it otherwise (the classic root convention).
"""

from __future__ import annotations

import numpy as np

from animgan.formats.bvh import POSITION_CHANNELS, ROTATION_CHANNELS, Bvh


def axis_matrices(axis: str, rad: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about one coordinate axis."""
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    c, s = np.cos(rad), np.sin(rad)
    m = np.zeros(rad.shape + (3, 3))
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., j, k] = -s
    m[..., k, j] = s
    return m


def euler_matrices(order: str, degrees: np.ndarray) -> np.ndarray:
    """Intrinsic Euler angles (..., len(order)) -> matrices: "ZXY" gives Rz @ Rx @ Ry, as scipy's
    from_euler("ZXY").  Hand-written because it is the hot path: one call for every joint that
    shares an order; each further axis mixes two columns in place (M @ R_axis) instead of a
    3x3 matmul: 18 ms against 30 ms for three matrices and two matmuls, and 84 ms for scipy's
    from_euler(...).as_matrix(), on 2,752 frames x 31 joints (measured)."""
    rad = np.radians(degrees)
    out = axis_matrices(order[0], rad[..., 0])
    for n in range(1, len(order)):
        i = "XYZ".index(order[n])
        j, k = (i + 1) % 3, (i + 2) % 3
        c, s = np.cos(rad[..., n])[..., None], np.sin(rad[..., n])[..., None]
        col_j, col_k = out[..., :, j].copy(), out[..., :, k].copy()
        out[..., :, j] = col_j * c + col_k * s
        out[..., :, k] = col_k * c - col_j * s
    return out


def _translation_replaces_offset(median: np.ndarray, offset: np.ndarray) -> bool:
    """Translation channels replace the OFFSET (Blender's and bvhio's reading, and what the
    Bandai-Namco and Blender all-channel exports mean), unless they look like small deltas
    added to a substantial offset (`median`: the channels' per-axis median over the take)."""
    med = np.linalg.norm(median)
    off = np.linalg.norm(offset)
    return not (off > 0 and med < 0.1 * off)


def local_transforms(bvh: Bvh) -> tuple[np.ndarray, np.ndarray]:
    """Per node local rotation matrices (F, N, 3, 3) and translations (F, N, 3)."""
    rot, trans = _local_node_major(bvh)
    return rot.transpose(1, 0, 2, 3), trans.transpose(1, 0, 2)


def _replaced_offsets(bvh: Bvh, needed: np.ndarray | None = None) -> dict[int, bool]:
    """Node -> whether its translation channels replace its OFFSET, decided over all frames
    (so a take computed in frame chunks decides as one computed whole).  One median over every
    such node's columns: a call per node cost 1.5 of a build's 26 s on the Bandai corpora,
    where each of 22 joints carries translations (measured); the medians are the same."""
    nodes, cols = [], []
    for i, (chs, sl) in enumerate(zip(bvh.channels, bvh.channel_slices())):
        pcols = {POSITION_CHANNELS[c]: sl.start + k for k, c in enumerate(chs) if c in POSITION_CHANNELS}
        if len(pcols) != 3 or (needed is not None and not needed[i]):
            continue
        nodes.append(i)
        cols += [pcols[0], pcols[1], pcols[2]]
    if not nodes:
        return {}
    med = np.median(bvh.motion[:, cols], axis=0).reshape(-1, 3)
    return {i: _translation_replaces_offset(m, bvh.offsets[i]) for i, m in zip(nodes, med)}


def _local_node_major(
    bvh: Bvh, needed: np.ndarray | None = None, frames: slice = slice(None), replaced: dict[int, bool] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """local_transforms laid out node-major, (N, F, 3, 3) and (N, F, 3): forward kinematics
    then touches whole contiguous (F, 3, 3) blocks per node, with no transposed copy.  With
    `needed` (a bool per node) the other nodes keep the rest transform; with `frames`, only
    those frames (`replaced`: _replaced_offsets over all frames)."""
    motion = bvh.motion[frames]
    F, N = len(motion), len(bvh.names)
    if replaced is None:
        replaced = _replaced_offsets(bvh, needed)
    rot = np.empty((N, F, 3, 3))
    rot[:] = np.eye(3)
    trans = np.empty((N, F, 3))
    trans[:] = bvh.offsets[:, None, :]
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    for i, (chs, sl) in enumerate(zip(bvh.channels, bvh.channel_slices())):
        if not chs or (needed is not None and not needed[i]):
            continue
        rcols = [k for k, c in enumerate(chs) if c in ROTATION_CHANNELS]
        if rcols:
            order = "".join(ROTATION_CHANNELS[chs[k]] for k in rcols)
            nodes, cols = groups.setdefault(order, ([], []))
            nodes.append(i)
            cols.append([sl.start + k for k in rcols])
        pcols = [(k, POSITION_CHANNELS[c]) for k, c in enumerate(chs) if c in POSITION_CHANNELS]
        if pcols:
            data = motion[:, sl]
            pos = np.zeros((F, 3))
            for k, axis in pcols:
                pos[:, axis] = data[:, k]
            if replaced.get(i, False):
                trans[i] = pos
            else:
                trans[i] = bvh.offsets[i] + pos
    for order, (nodes, cols) in groups.items():  # one vectorised call per Euler order
        angles = motion[:, np.array(cols)].transpose(1, 0, 2)  # (nodes, F, axes)
        rot[nodes] = euler_matrices(order, angles)
    return rot, trans


# Frames per forward-kinematics pass: its (nodes, frames, 3, 3) temporaries stay ~4 MB on a
# 40-node rig, and stay in cache (CMU 01_01: 17 ms against 23 ms for one whole-take pass).
FK_CHUNK_FRAMES = 512


def _ancestors(bvh: Bvh, nodes) -> np.ndarray:
    """A bool per node: the given nodes and every ancestor of theirs."""
    needed = np.zeros(len(bvh.names), dtype=bool)
    for i in nodes:
        while i >= 0 and not needed[i]:
            needed[i] = True
            i = bvh.parents[i]
    return needed


def forward(bvh: Bvh, pos_nodes, rot_nodes=(), needed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World positions of `pos_nodes` and rotations of `rot_nodes`, node-major: (P, F, 3) and
    (R, F, 3, 3), file units/axes.  Computed over chunks of frames, so only the outputs are
    take-sized: the whole-take transforms of every node cost 14x the file (93 MB CMU file:
    1.2 GB).  A frame's result does not depend on the chunking (per-frame arithmetic only)."""
    pos_nodes, rot_nodes = list(pos_nodes), list(rot_nodes)
    if needed is None:
        needed = _ancestors(bvh, pos_nodes + rot_nodes)
    replaced = _replaced_offsets(bvh, needed)
    F = bvh.n_frames
    pos_out = np.empty((len(pos_nodes), F, 3))
    rot_out = np.empty((len(rot_nodes), F, 3, 3))
    for a in range(0, F, FK_CHUNK_FRAMES):
        frames = slice(a, min(a + FK_CHUNK_FRAMES, F))
        rot, trans = _local_node_major(bvh, needed, frames, replaced)
        g, pos = _chain(bvh, needed, rot, trans)
        pos_out[:, frames] = pos[pos_nodes]
        rot_out[:, frames] = g[rot_nodes]
    return pos_out, rot_out


def _chain(bvh: Bvh, needed: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local transforms (node-major) -> world rotations and positions of the `needed` nodes."""
    g = np.empty_like(rot)
    pos = np.empty_like(trans)
    for i, p in enumerate(bvh.parents):  # nodes are in declaration (parent-first) order
        if not needed[i]:
            continue
        if p < 0:
            g[i] = rot[i]
            pos[i] = trans[i]
        else:
            if bvh.channels[i]:
                np.matmul(g[p], rot[i], out=g[i])
            else:
                g[i] = g[p]
            pos[i] = pos[p] + np.matmul(g[p], trans[i][..., None])[..., 0]
    return g, pos


def world(bvh: Bvh, only=None) -> tuple[np.ndarray, np.ndarray]:
    """World positions (F, N, 3) and rotations (F, N, 3, 3) of every node, file units/axes.
    With `only` (node indices), just those nodes and their ancestors are computed and the rest
    are NaN: the adapter needs ~20 of a rig's nodes, and a Mixamo rig has 65 with the fingers."""
    N = len(bvh.names)
    needed = _ancestors(bvh, range(N) if only is None else only)
    pos, g = forward(bvh, range(N), range(N), needed)
    g[~needed] = np.nan
    pos[~needed] = np.nan
    return pos.transpose(1, 0, 2), g.transpose(1, 0, 2, 3)
