"""BVH: reader (full grammar), writer, and the adapter that hands body points to retargeting.

Grammar handled: any of the six Euler orders per joint (they may differ within a file), 0, 3 or 6
channels on any joint, End Sites, tabs, CRLF, odd spacing, several ROOTs.  The motion block is
parsed in one numpy call and forward kinematics is vectorised over frames.  Rotations compose in
the listed channel order (intrinsic): `Zrotation Xrotation Yrotation` is R = Rz Rx Ry.
Translation channels on a joint replace its OFFSET when their values sit at the offset (Bandai,
Blender with all channels), and add to it otherwise (the classic root convention).
"""
from __future__ import annotations

import functools
import io
import json
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from animgan.adapters.base import Adapter, AdapterError, Source, file_version, is_file, read_source, register
from animgan.core import skeleton as sk
from animgan.core.motion import Provenance, Take
from animgan.ops import rigmap
from animgan.ops.retarget import CANONICAL_LEG, CHEST_FRACTION, FOOT_PITCH_RANGE, SPINE_FRACTION, pitch_below_level
from scipy.spatial.transform import Rotation

MAX_VALUES = 400_000_000          # frames x channels, checked before allocating
MAX_JOINTS = 4096
MAX_COORD_M = 1.0e4               # a joint 10 km from the origin is corrupt data (as markersets)
_ROT = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
_POS = {"xposition": 0, "yposition": 1, "zposition": 2}

# Length units a rig may be in, metres per unit.  "cmu" is the CMU ASF unit (1/0.45 inch) that
# the cgspeed BVH conversion keeps.
UNITS = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048, "cmu": 0.0254 / 0.45}
TYPICAL_LEG_M = 0.86              # hip-to-ankle of an adult (0.49 H at H = 1.75 m)


class BvhFormatError(ValueError):
    pass


@dataclass
class Bvh:
    """A parsed BVH file.  `channels[i]` lists node i's channel names (empty for end sites);
    `motion` is (frames, total channels) in file order."""
    names: list[str]
    parents: list[int]
    offsets: np.ndarray
    channels: list[list[str]]
    is_end: list[bool]
    frame_time: float
    motion: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    def rig(self) -> rigmap.Rig:
        return rigmap.Rig(tuple(self.names), tuple(self.parents), self.offsets, tuple(self.is_end))

    def channel_slices(self) -> list[slice]:
        out, k = [], 0
        for ch in self.channels:
            out.append(slice(k, k + len(ch)))
            k += len(ch)
        return out


# ---------------------------------------------------------------------------------------- read
def parse(text: str) -> Bvh:
    """Parse BVH text.  Raises BvhFormatError with a precise reason."""
    m = re.search(r"^\s*MOTION\s*$", text, flags=re.MULTILINE | re.IGNORECASE)
    if m is None:
        raise BvhFormatError("no MOTION section")
    names, parents, offsets, channels, is_end = _hierarchy(text[: m.start()])
    # positions into `text`, not slices of it: each slice of the motion block copied the file
    frames, frame_time, data_start = _parse_motion_header(text, m.end())
    n_ch = sum(len(c) for c in channels)
    if frames * max(n_ch, 1) > MAX_VALUES:
        raise BvhFormatError(f"{frames} frames x {n_ch} channels exceeds the {MAX_VALUES}-value limit")
    if n_ch == 0:
        raise BvhFormatError("no channels in the hierarchy")
    values, count = _motion_values(text, data_start, frames * n_ch)
    if count % n_ch:
        raise BvhFormatError(f"motion data ends mid-frame: {count} values is not a multiple "
                             f"of {n_ch} channels (truncated file?)")
    found = count // n_ch
    if found < frames:
        raise BvhFormatError(f"truncated: header says {frames} frames, file has {found}")
    motion = values.reshape(frames, n_ch)
    if not np.isfinite(motion).all():
        bad = int(np.argwhere(~np.isfinite(motion))[0, 0])
        raise BvhFormatError(f"non-finite value (NaN or infinity) in frame {bad}")
    return Bvh(list(names), list(parents), np.array(offsets, dtype=np.float64).reshape(-1, 3),
               [list(c) for c in channels], list(is_end), frame_time, motion)


@functools.lru_cache(maxsize=64)
def _hierarchy(head: str):
    """_parse_hierarchy once per distinct header: a corpus shares one rig, and the token loop
    cost 0.2 ms of a 100-frame take's 5 ms (measured).  Frozen, so no caller edits the cache."""
    names, parents, offsets, channels, is_end = _parse_hierarchy(head)
    return tuple(names), tuple(parents), tuple(map(tuple, offsets)), tuple(map(tuple, channels)), tuple(is_end)


MOTION_CHUNK_CHARS = 1 << 22      # the motion block is parsed in pieces of about 4 MB of text


def _motion_values(text: str, start: int, want: int) -> tuple[np.ndarray, int]:
    """The first `want` numbers of the motion block (text[start:]) and how many it holds.

    Parsed a chunk of whole lines at a time into one preallocated array: parsing the block at
    once held two more copies of its text, a list of its lines and the values a second time.
    Numbers past `want` are parsed (a bad one is still an error) and counted, not kept.  The array is at most what the text can hold (a number and a separator
    per value), so a header claiming more frames than the file has allocates no more."""
    out = np.empty(min(want, (len(text) - start + 1) // 2))
    filled = count = 0
    for a, b in _line_chunks(text, start, MOTION_CHUNK_CHARS):
        vals = _chunk_values(text[a:b])
        n = min(len(vals), len(out) - filled)
        out[filled: filled + n] = vals[:n]
        filled += n
        count += len(vals)
    return out[:filled], count


def _line_chunks(text: str, start: int, size: int) -> Iterator[tuple[int, int]]:
    """(start, end) of consecutive runs of whole lines of text[start:], about `size` chars each."""
    while start < len(text):
        cut = text.find("\n", min(start + size, len(text)))
        end = len(text) if cut < 0 else cut + 1
        yield start, end
        start = end


def _chunk_values(chunk: str) -> np.ndarray:
    """Every number of some whole lines, in order.  numpy's C line parser (loadtxt) first, ~1.4x
    faster than fromstring (0.49 vs 0.74 ms on a 100-frame Xia take, 13 vs 22 ms on CMU 01_01);
    its strict layout (the same count on every line, no comments) fails on frames wrapped
    over lines, which then take fromstring's one pass over any whitespace."""
    if not chunk or chunk.isspace():
        return np.zeros(0)      # (fromstring reads blank text as [-1.0])
    try:
        return np.loadtxt(chunk.splitlines(), dtype=np.float64, comments=None, ndmin=2).ravel()
    except ValueError:
        pass
    try:  # numpy >= 2 refuses trailing non-numbers
        return np.fromstring(chunk, sep=" ")
    except ValueError:
        bad = next((t for t in chunk.split() if not _is_number(t)), "?")
        raise BvhFormatError(f"non-numeric value {bad[:20]!r} in the motion data") from None


def _is_number(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def _parse_hierarchy(head: str):
    text = head.replace("{", " { ").replace("}", " } ")
    lines = [ln.split() for ln in text.splitlines()]
    toks: list[str] = [t for ln in lines for t in ln]
    if not toks or toks[0].upper() != "HIERARCHY":
        raise BvhFormatError("does not start with HIERARCHY")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    is_end: list[bool] = []
    stack: list[int] = []
    pending: int | None = None
    i = 1
    n = len(toks)

    def take_floats(k, count):
        try:
            return [float(x) for x in toks[k: k + count]], k + count
        except ValueError:
            raise BvhFormatError(f"expected {count} numbers after {toks[k - 1]}") from None

    while i < n:
        t = toks[i]
        u = t.upper()
        if u in ("ROOT", "JOINT") or (u == "END" and i + 1 < n and toks[i + 1].upper() == "SITE"):
            if u == "END":
                parent = stack[-1] if stack else -1
                if parent < 0:
                    raise BvhFormatError("End Site outside a joint")
                name = names[parent] + "_EndSite"
                i += 2
                end = True
            else:
                j = i + 1
                parts = []
                while j < n and toks[j] != "{":
                    parts.append(toks[j])
                    j += 1
                if not parts:
                    raise BvhFormatError(f"{t} without a name")
                name = " ".join(parts)
                if u == "JOINT" and not stack:
                    raise BvhFormatError(f"JOINT {name} outside ROOT")
                if u == "ROOT" and stack:   # would silently cut the enclosing joint's subtree off
                    raise BvhFormatError(f"ROOT {name} inside joint {names[stack[-1]]} (unbalanced braces?)")
                parent = stack[-1] if (u == "JOINT") else -1
                i = j
                end = False
            if i >= n or toks[i] != "{":
                raise BvhFormatError(f"missing '{{' after {name}")
            if not end and name in names:
                raise BvhFormatError(f"duplicate joint name {name!r}")
            if len(names) >= MAX_JOINTS:
                raise BvhFormatError(f"more than {MAX_JOINTS} joints")
            names.append(name)
            parents.append(parent)
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            is_end.append(end)
            stack.append(len(names) - 1)
            pending = len(names) - 1
            i += 1
        elif u == "OFFSET":
            if pending is None:
                raise BvhFormatError("OFFSET outside a joint")
            vals, i = take_floats(i + 1, 3)
            if len(vals) != 3 or not np.isfinite(vals).all():
                raise BvhFormatError(f"bad OFFSET for {names[stack[-1]]}")
            offsets[stack[-1]] = vals
        elif u == "CHANNELS":
            if not stack:
                raise BvhFormatError("CHANNELS outside a joint")
            try:
                count = int(toks[i + 1])
            except (ValueError, IndexError):
                raise BvhFormatError("CHANNELS without a count") from None
            if count not in (0, 1, 2, 3, 4, 5, 6):
                raise BvhFormatError(f"CHANNELS {count} for {names[stack[-1]]} (0 to 6 allowed)")
            chs = [c.lower() for c in toks[i + 2: i + 2 + count]]
            if len(chs) != count or any(c not in _ROT and c not in _POS for c in chs):
                raise BvhFormatError(f"bad channel list for {names[stack[-1]]}: {' '.join(toks[i + 2: i + 2 + count])}")
            if len(set(chs)) != len(chs):
                raise BvhFormatError(f"repeated channel for {names[stack[-1]]}")
            if is_end[stack[-1]]:
                raise BvhFormatError("End Site with channels")
            channels[stack[-1]] = chs
            i += 2 + count
        elif t == "}":
            if not stack:
                raise BvhFormatError("unbalanced '}'")
            stack.pop()
            i += 1
        else:
            raise BvhFormatError(f"unexpected token {t!r} in HIERARCHY")
    if stack:
        raise BvhFormatError("unclosed '{' in HIERARCHY (truncated?)")
    if not names:
        raise BvhFormatError("no ROOT joint")
    return names, parents, offsets, channels, is_end


_MOTION_HEADER = re.compile(r"\s*Frames\s*:?\s*(\S+)\s*\n?\s*Frame\s+Time\s*:?\s*(\S+)[ \t]*(?:\r?\n|$)",
                            flags=re.IGNORECASE)


def _parse_motion_header(text: str, pos: int = 0) -> tuple[int, float, int]:
    """(frames, frame time, where the motion numbers start) from the lines at text[pos:]."""
    m = _MOTION_HEADER.match(text, pos)
    if m is None:
        raise BvhFormatError("MOTION section lacks 'Frames:' and 'Frame Time:'")
    try:
        frames = int(m.group(1))
        frame_time = float(m.group(2))
    except ValueError:
        raise BvhFormatError(f"bad Frames/Frame Time: {m.group(1)!r} {m.group(2)!r}") from None
    if frames < 1:
        raise BvhFormatError(f"Frames: {frames} (need at least 1)")
    if not np.isfinite(frame_time) or frame_time <= 0 or frame_time > 10:
        raise BvhFormatError(f"Frame Time: {frame_time} s is not a usable frame time")
    return frames, frame_time, m.end()


def read(path: str | Path) -> Bvh:
    """Read a BVH file; errors name the file."""
    return parse_source(read_source(path))


def parse_source(src: Source) -> Bvh:
    try:
        return parse(src.text())
    except BvhFormatError as e:
        raise AdapterError(src.path, f"BVH: {e}") from None


# ---------------------------------------------------------------------------------- kinematics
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


def _translation_replaces_offset(pos: np.ndarray, offset: np.ndarray) -> bool:
    """Translation channels replace the OFFSET (Blender's and bvhio's reading, and what the
    Bandai-Namco and Blender all-channel exports mean), unless they look like small deltas
    added to a substantial offset."""
    med = np.linalg.norm(np.median(pos, axis=0))
    off = np.linalg.norm(offset)
    return not (off > 0 and med < 0.1 * off)


def local_transforms(bvh: Bvh) -> tuple[np.ndarray, np.ndarray]:
    """Per node local rotation matrices (F, N, 3, 3) and translations (F, N, 3)."""
    rot, trans = _local_node_major(bvh)
    return rot.transpose(1, 0, 2, 3), trans.transpose(1, 0, 2)


def _replaced_offsets(bvh: Bvh, needed: np.ndarray | None = None) -> dict[int, bool]:
    """Node -> whether its translation channels replace its OFFSET, decided over all frames
    (so a take computed in frame chunks decides as one computed whole)."""
    F = bvh.n_frames
    out = {}
    for i, (chs, sl) in enumerate(zip(bvh.channels, bvh.channel_slices())):
        pcols = [(k, _POS[c]) for k, c in enumerate(chs) if c in _POS]
        if len(pcols) != 3 or (needed is not None and not needed[i]):
            continue
        pos = np.zeros((F, 3))
        for k, axis in pcols:
            pos[:, axis] = bvh.motion[:, sl.start + k]
        out[i] = _translation_replaces_offset(pos, bvh.offsets[i])
    return out


def _local_node_major(bvh: Bvh, needed: np.ndarray | None = None, frames: slice = slice(None),
                      replaced: dict[int, bool] | None = None) -> tuple[np.ndarray, np.ndarray]:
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
        rcols = [k for k, c in enumerate(chs) if c in _ROT]
        if rcols:
            order = "".join(_ROT[chs[k]] for k in rcols)
            nodes, cols = groups.setdefault(order, ([], []))
            nodes.append(i)
            cols.append([sl.start + k for k in rcols])
        pcols = [(k, _POS[c]) for k, c in enumerate(chs) if c in _POS]
        if pcols:
            data = motion[:, sl]
            pos = np.zeros((F, 3))
            for k, axis in pcols:
                pos[:, axis] = data[:, k]
            if replaced.get(i, False):
                trans[i] = pos
            else:
                trans[i] = bvh.offsets[i] + pos
    for order, (nodes, cols) in groups.items():   # one vectorised call per Euler order
        angles = motion[:, np.array(cols)].transpose(1, 0, 2)    # (nodes, F, axes)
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


# --------------------------------------------------------------------------------------- write
def format_bvh(bvh: Bvh, precision: int = 6) -> str:
    out = io.StringIO()
    out.write("HIERARCHY\n")
    kids: dict[int, list[int]] = {}
    for i, p in enumerate(bvh.parents):
        kids.setdefault(p, []).append(i)

    def emit(i, depth):
        ind = "\t" * depth
        if bvh.is_end[i]:
            out.write(f"{ind}End Site\n{ind}{{\n")
        else:
            out.write(f"{ind}{'ROOT' if bvh.parents[i] < 0 else 'JOINT'} {bvh.names[i]}\n{ind}{{\n")
        o = bvh.offsets[i]
        out.write(f"{ind}\tOFFSET {o[0]:.{precision}f} {o[1]:.{precision}f} {o[2]:.{precision}f}\n")
        if not bvh.is_end[i]:
            names = [c[0].upper() + c[1:] for c in bvh.channels[i]]
            out.write(f"{ind}\tCHANNELS {len(names)} {' '.join(names)}\n")
        for c in kids.get(i, []):
            emit(c, depth + 1)
        out.write(f"{ind}}}\n")
    for r in kids.get(-1, []):
        emit(r, 0)
    out.write(f"MOTION\nFrames: {bvh.n_frames}\nFrame Time: {bvh.frame_time:.7f}\n")
    np.savetxt(out, bvh.motion, fmt=f"%.{precision}f", delimiter=" ")
    return out.getvalue()


def write(path: str | Path, bvh: Bvh) -> None:
    """Write atomically (temporary name, then rename)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(format_bvh(bvh))
    tmp.replace(path)


CANONICAL_ROOT_CHANNELS = ["xposition", "yposition", "zposition", "zrotation", "xrotation", "yrotation"]
CANONICAL_CHANNELS = ["zrotation", "xrotation", "yrotation"]


def canonical_hierarchy() -> tuple[list[str], list[int], np.ndarray, list[bool]]:
    """The canonical skeleton as BVH nodes (joints and their End Sites), parents first."""
    names, parents, offsets, is_end = [], [], [], []
    index = {}

    def add(j, parent_node):
        index[j] = len(names)
        names.append(sk.JOINTS[j])
        parents.append(parent_node)
        offsets.append(sk.OFFSETS[j])
        is_end.append(False)
        me = index[j]
        for c in sk.children(j):
            add(c, me)
        if j in sk.END_SITES:
            names.append(sk.JOINTS[j] + "_EndSite")
            parents.append(me)
            offsets.append(sk.END_SITES[j])
            is_end.append(True)
    add(0, -1)
    return names, parents, np.array(offsets), is_end


def clip_to_bvh(rotations: np.ndarray, root_position: np.ndarray, fps: float = 5.0) -> Bvh:
    """A canonical clip as a BVH (metres, Y up, Frame Time 1/fps), ZXY Euler channels."""
    names, parents, offsets, is_end = canonical_hierarchy()
    order = [sk.INDEX[n] for n, e in zip(names, is_end) if not e]
    q = np.asarray(rotations, dtype=np.float64)[:, order]
    T = q.shape[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal lock: the angles are still a valid decomposition
        eul = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_euler("ZXY", degrees=True)
    eul = eul.reshape(T, len(order), 3)
    motion = np.concatenate([np.asarray(root_position, dtype=np.float64),
                             eul.reshape(T, -1)], axis=1)
    channels = [[] if e else (CANONICAL_ROOT_CHANNELS if p < 0 else CANONICAL_CHANNELS)
                for p, e in zip(parents, is_end)]
    offs = offsets.copy()
    offs[0] = 0.0  # root position channels carry the absolute hips position
    return Bvh(names, parents, offs, channels, is_end, 1.0 / fps, motion)


def bvh_to_canonical(bvh: Bvh) -> tuple[np.ndarray, np.ndarray]:
    """Read back a file written by clip_to_bvh: (rotations (T, 21, 4), root (T, 3))."""
    rot, trans = local_transforms(bvh)
    idx = {n: i for i, n in enumerate(bvh.names)}
    try:
        cols = [idx[n] for n in sk.JOINTS]
    except KeyError as e:
        raise BvhFormatError(f"not a canonical animgan BVH: no joint {e}") from None
    m = rot[:, cols]
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat(scalar_first=True).reshape(len(m), sk.N_JOINTS, 4)
    from animgan.ops.quaternion import make_continuous
    return make_continuous(q), trans[:, cols[0]]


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


def detect_unit(leg_file_units: float) -> str:
    return min(UNITS, key=lambda u: abs(np.log(leg_file_units * UNITS[u] / TYPICAL_LEG_M)))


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
        raise AdapterError(path, f"not a humanoid: the trunk is {angle:.0f} degrees from the legs' up direction "
                                 f"(a horizontal body) and its proportions are not human (trunk/leg "
                                 f"{proportions['trunk_to_leg']:.2f}, arm/leg {proportions['arm_to_leg']:.2f})")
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
    data = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise ValueError(f"{path}: a joint mapping is a JSON object of canonical point -> joint name")
    return data


def _to_metres(pos: np.ndarray, R: np.ndarray, scale: float, path) -> np.ndarray:
    """(F, U, 3) file positions -> metres, Y up, refusing corrupt coordinates.  A chunk of frames
    at a time, so the product's temporaries are not take-sized (values as one whole pass)."""
    out = np.empty(pos.shape)
    for a in range(0, len(pos), FK_CHUNK_FRAMES):
        b = min(a + FK_CHUNK_FRAMES, len(pos))
        out[a:b] = np.einsum("ij,fnj->fni", R, pos[a:b, np.arange(pos.shape[1])]) * scale
        ok = np.abs(out[a:b]) <= MAX_COORD_M
        if not ok.all():   # NaN fails too; corrupt numbers would overflow later
            f = a + int(np.argwhere(~ok)[0, 0])
            raise AdapterError(path, f"frame {f}: a joint lies over {MAX_COORD_M:g} m from the origin (corrupt data)")
    return out


def body_points(bvh: Bvh, path, unit: str | None = None, user_map: dict[str, str] | None = None,
                up: str | None = None) -> tuple[dict[str, np.ndarray], dict]:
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
    pos = pos_nm.transpose(1, 0, 2)                      # (F, U, 3)
    if up is None:
        R = detect_up(pos, rigmap.RigMap(n))
        up_axis = {0: "x", 1: "y", 2: "z"}[int(np.argmax(np.abs(R.T @ [0, 1, 0])))]
    else:
        R = {"y": np.eye(3), "z": Rotation.from_euler("x", -90, degrees=True).as_matrix()}[up.lower()]
        up_axis = up.lower()
    leg = np.median(np.linalg.norm(pos[:, n["LeftLeg"]] - pos[:, n["LeftUpLeg"]], axis=1) +
                    np.linalg.norm(pos[:, n["LeftFoot"]] - pos[:, n["LeftLeg"]], axis=1))
    if not leg > 0:
        raise AdapterError(path, "legs have zero length")
    unit = unit or detect_unit(leg)
    scale = UNITS[unit]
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
        grot = rot_nm.transpose(1, 0, 2, 3)              # (F, 3, 3, 3): head, left hand, right hand
        markers = (("Head", "HeadFront", rig.forward), ("LeftHand", "LeftHandUp", rig.up),
                   ("RightHand", "RightHandUp", rig.up))
        for k, (joint, point, local) in enumerate(markers):
            # with every channel at zero a BVH joint's world rotation is the identity, so the rest
            # direction is also the direction in the joint's own frame
            pts[point] = P[:, n[joint]] + 0.1 * np.einsum("ij,fjk,k->fi", R, grot[:, k], local)
    props = rig.proportions
    _check_humanoid(pts, props, path)
    info = {"unit": unit, "up_axis": up_axis, "mapping": rmap.method, **{k: round(v, 3) for k, v in props.items()},
            "source_leg_m": float(leg * scale), "root_scale": float(CANONICAL_LEG / (leg * scale)),
            "joints": {k: bvh.names[v] for k, v in rmap.nodes.items()}}
    return pts, info


@dataclass(frozen=True)
class RigAnalysis:
    """What every take on one rig needs from it, worked out once per rig (a corpus shares one):
    the mapping, the nodes forward kinematics must reach, and rest-pose measures.  Shared
    between takes through a cache, so nothing here is edited after it is made."""
    rmap: rigmap.RigMap
    used: tuple[int, ...]                  # mapped nodes and the spine chain, sorted
    rest: np.ndarray                       # (N, 3) rest positions, read-only
    proportions: dict[str, float]
    up: np.ndarray                         # rest-pose up (feet -> head), unit
    forward: np.ndarray | None             # rest-pose facing direction, unit; None if undefined
    foot_pitch: float | None               # Take.foot_pitch from a standing rest pose, else None


def analyse_rig(bvh: Bvh, user_map: dict[str, str] | None = None) -> RigAnalysis:
    """The rig analysis of a parsed file (raises rigmap.RigError for a rig that does not map).
    Mapping, rest pose and proportions cost 0.3 ms a take, repeated for every take of a
    corpus (measured)."""
    return _analyse(tuple(bvh.names), tuple(bvh.parents), bvh.offsets.astype(np.float64).tobytes(),
                    tuple(bvh.is_end), tuple(sorted(user_map.items())) if user_map else None)


@functools.lru_cache(maxsize=64)
def _analyse(names, parents, offsets: bytes, is_end, user_map) -> RigAnalysis:
    rig = rigmap.Rig(names, parents, np.frombuffer(offsets, dtype=np.float64).reshape(-1, 3), is_end)
    rmap = rigmap.map_rig(rig, dict(user_map) if user_map else None)
    rest = rig.rest_positions()
    rest.setflags(write=False)
    up = _rest_up(rest, rmap.nodes)
    return RigAnalysis(rmap, tuple(sorted({*rmap.nodes.values(), *rmap.spine_chain})), rest,
                       rest_proportions(rig, rmap), up, _rest_forward(rest, rmap.nodes),
                       _rest_foot_pitch(rest, rmap.nodes, up))


def _rest_foot_pitch(rest: np.ndarray, n: dict[str, int], up: np.ndarray) -> float | None:
    """The rest pose's flat-foot pitch, when the rest pose stands: both legs within 30 degrees of
    straight down and both feet pointing down by a pitch a standing foot has.  Bandai-Namco's rest
    pose points the feet up (-89 degrees), so its takes are measured instead (retarget)."""
    pitches = []
    for side in ("Left", "Right"):
        if side + "ToeBase" not in n:
            return None
        leg = rest[n[side + "Foot"]] - rest[n[side + "UpLeg"]]
        if np.dot(leg, up) > -np.cos(np.radians(30.0)) * np.linalg.norm(leg):   # CMU: 20, splayed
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


CMU_STEM = re.compile(r"(?:cmu_|npybvh_example_cmu|pybvh_cmu_)?(\d{1,3})_(\d{1,3})(?:_.*)?$")


def label_files(path: Path) -> list[Path]:
    """The files beside `path` that labels_for may read, present or not (the build hashes them
    with the take, so an edited sidecar or description table relabels it)."""
    files = [path.with_suffix(".json"), path.with_suffix(".labels.json")]
    if CMU_STEM.match(path.stem):
        files += sorted(path.parent.glob("*CMU*data*.csv"))
    return files


def labels_for(path: Path) -> dict:
    """Labels and metadata from the file name and the files beside it."""
    stem = path.stem
    out: dict = {"dataset": path.parent.name or "bvh", "label": None, "style": None, "subject": None,
                 "text": [], "tags": [], "meta": {}}
    m = re.match(r"dataset-(\d+)_(.+?)_(.+)_(\d{3})$", stem)
    if m:  # Bandai-Namco: dataset-<n>_<content>_<style>_<take>
        out.update(dataset=f"bandai-namco-{m.group(1)}", label=m.group(2), style=m.group(3))
        out["meta"]["take"] = m.group(4)
        side = path.with_suffix(".json")
        if is_file(side) and side.stat().st_size < 65536:
            try:
                ids = json.loads(side.read_text())
                if isinstance(ids, dict):
                    out["meta"]["label_ids"] = {k: v for k, v in ids.items() if isinstance(v, (int, str))}
            except (json.JSONDecodeError, UnicodeDecodeError):
                out["tags"].append("bad-sidecar-json")
        return out
    styles = ("angry", "childlike", "depressed", "neutral", "old", "proud", "sexy", "strutting")
    m = re.match(rf"(?:xia_)?({'|'.join(styles)})_(\d+)_(\d+)$", stem)
    if m:  # Xia et al. 2015 style set: <style>_<motion>_<take>
        out.update(dataset="xia", label=None, style=m.group(1))
        out["meta"]["xia_motion"] = m.group(2)
        return out
    m = CMU_STEM.match(stem)
    if m:  # CMU subject_trial
        subject, trial = int(m.group(1)), int(m.group(2))
        out.update(dataset="cmu", subject=str(subject))
        desc = _cmu_descriptions(path.parent).get((subject, trial))
        if desc:
            out["label"] = desc
            out["text"] = [desc]
        return out
    side = path.with_suffix(".labels.json")   # animgan's own sidecar: {"label", "style", "subject"}
    if is_file(side) and side.stat().st_size < 65536:
        try:
            meta = json.loads(side.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            meta = None
        if isinstance(meta, dict):
            # a user's sidecar names its own data set (else the folder does); the sample writers name theirs
            out.update(**{k: str(meta[k]) for k in ("dataset", "label", "style", "subject") if meta.get(k) is not None})
            if meta.get("rig") is not None:
                out["meta"]["sample_rig"] = str(meta["rig"])
            if isinstance(meta.get("take"), str) and meta["take"]:
                out["meta"]["take_id"] = meta["take"]     # the take across files and formats (splits)
            return out
    out["label"] = stem
    return out


def cmu_description(folders: list[Path], subject: int, trial: int) -> str | None:
    """The CMU trial description from the first `*CMU*data*.csv` table in `folders` that has it."""
    for folder in folders:
        desc = _cmu_descriptions(folder).get((subject, trial))
        if desc:
            return desc
    return None


def cmu_tables(folders: list[Path]) -> list[Path]:
    """The CMU description tables in `folders` (companions of a take they may label)."""
    return [f for folder in folders for f in sorted(folder.glob("*CMU*data*.csv"))]


def _cmu_descriptions(folder: Path) -> dict[tuple[int, int], str]:
    """(subject, trial) -> description, from the CMU table(s) in `folder`."""
    table: dict[tuple[int, int], str] = {}
    for csv_path in sorted(folder.glob("*CMU*data*.csv")):
        try:
            st = csv_path.stat()
        except OSError:
            continue
        if st.st_size <= 50_000_000:
            table.update(_cmu_table(str(csv_path), file_version(st)))
    return table


@functools.lru_cache(maxsize=8)
def _cmu_table(csv_path: str, version: tuple[int, ...]) -> dict[tuple[int, int], str]:
    """One description table, read once per build (keyed by size and mtime, so an edited table
    is read again): reading it for every take cost 13 ms a file on a CMU folder (profiled)."""
    import csv
    table = {}
    try:
        with open(csv_path, newline="", encoding="utf-8", errors="replace") as f:
            for row in csv.DictReader(f):
                try:
                    table[(int(row["Subject"]), int(row["Trial #"]))] = row["Motion Description"].strip()
                except (KeyError, ValueError, TypeError, AttributeError):
                    continue
    except (OSError, csv.Error):   # a damaged description table costs the labels, not the take
        return {}
    return table


def read_takes(path: str | Path, unit: str | None = None, joint_map: str | Path | None = None,
               up: str | None = None, **_: object) -> Iterator[Take]:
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
    pitch = analyse_rig(bvh, user_map).foot_pitch     # cached by body_points: no second analysis
    info["rest_foot_pitch_deg"] = None if pitch is None else round(float(np.degrees(pitch)), 1)
    n_frames, frame_time = bvh.n_frames, bvh.frame_time
    del bvh   # the source-rate motion is not needed past here: free it while the take is retargeted
    lab = labels_for(path)
    fps = 1.0 / frame_time
    prov = Provenance(
        source="bvh", dataset=lab["dataset"], source_path=str(path), source_sha256=sha,
        label=lab["label"], style=lab["style"], subject=lab["subject"], text=lab["text"],
        tags=lab["tags"], meta={**lab["meta"], **info, "source_frames": n_frames},
    )
    warnings_ = []
    if fps < 5.0:
        warnings_.append(f"{path}: Frame Time {frame_time:g} s is slower than 5 fps; the take is "
                         "upsampled (check the exporter's frame time)")
    yield Take(points=pts, times=np.arange(n_frames) * frame_time, source_fps=fps, provenance=prov,
               warnings=warnings_, foot_pitch=pitch)


ADAPTER = register(Adapter(name="bvh", extensions=(".bvh",), read=read_takes, companions=label_files))


# ------------------------------------------------------------------------------ sample corpus
# Rig variants the sample corpus writes, so the build meets names, orders, units and axes it must
# detect: (name style, Euler order, unit, up axis, translation channels on every joint).
SAMPLE_RIGS = {
    "canonical": (None, "ZXY", "m", "y", False),
    "cmu": ({"Chest": "Spine1", "Spine": "LowerBack", "LeftShoulder": "LeftShoulder"}, "ZYX", "cmu", "y", False),
    "mixamo": ("mixamorig:", "XYZ", "cm", "y", False),
    "bandai": ({"LeftShoulder": "Shoulder_L", "LeftArm": "UpperArm_L", "LeftForeArm": "LowerArm_L",
                "LeftHand": "Hand_L", "LeftUpLeg": "UpperLeg_L", "LeftLeg": "LowerLeg_L",
                "LeftFoot": "Foot_L", "LeftToeBase": "Toes_L"}, "YXZ", "cm", "z", True),
}


def _rename(name: str, style) -> str:
    if style is None:
        return name
    if isinstance(style, str):
        return style + name
    if name in style:
        return style[name]
    if name.startswith("Right"):
        left = "Left" + name[5:]
        if left in style:
            return style[left].replace("_L", "_R") if style[left].endswith("_L") else "Right" + style[left][4:]
    return name


def rig_bvh(rotations: np.ndarray, root_position: np.ndarray, fps: float, rig: str) -> Bvh:
    """A canonical motion written on one of the SAMPLE_RIGS (same geometry, other conventions)."""
    style, order, unit, up, all_pos = SAMPLE_RIGS[rig]
    names, parents, offsets, is_end = canonical_hierarchy()
    s = 1.0 / UNITS[unit]
    C = np.eye(3) if up == "y" else Rotation.from_euler("x", 90, degrees=True).as_matrix()  # Y-up -> Z-up
    joint_nodes = [i for i, e in enumerate(is_end) if not e]
    order_j = [sk.INDEX[names[i]] for i in joint_nodes]
    m = Rotation.from_quat(np.asarray(rotations, dtype=np.float64)[:, order_j].reshape(-1, 4), scalar_first=True).as_matrix()
    m = C @ m @ C.T  # the same pose seen in the rig's axes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        eul = Rotation.from_matrix(m).as_euler(order, degrees=True).reshape(len(rotations), len(joint_nodes), 3)
    offs = (offsets @ C.T) * s
    offs[0] = 0.0
    root = (np.asarray(root_position, dtype=np.float64) @ C.T) * s
    cols, channels = [], []
    rot_names = [f"{a.lower()}rotation" for a in order]
    k = 0
    for i, (p, e) in enumerate(zip(parents, is_end)):
        if e:
            channels.append([])
            continue
        if p < 0 or all_pos:
            channels.append(["xposition", "yposition", "zposition"] + rot_names)
            cols.append(root if p < 0 else np.broadcast_to(offs[i], root.shape))
        else:
            channels.append(rot_names)
        cols.append(eul[:, k])
        k += 1
    return Bvh([_rename(n, style) if not e else n for n, e in zip(names, is_end)], parents, offs,
               channels, is_end, 1.0 / fps, np.concatenate(cols, axis=1))


def write_sample(motion, folder: Path) -> list[Path]:
    """Sample-corpus writer: each motion on one rig variant, cycling through SAMPLE_RIGS."""
    rigs = list(SAMPLE_RIGS)
    rig = rigs[sum(map(ord, motion.name)) % len(rigs)]
    path = Path(folder) / f"{motion.name}.bvh"
    write(path, rig_bvh(motion.rotations, motion.root_position, motion.fps, rig))
    sidecar = path.with_suffix(".labels.json")
    sidecar.write_text(json.dumps({"dataset": "animgan-sample", "take": motion.name, "label": motion.label, "style": motion.style, "subject": motion.subject,
                                   "rig": rig}))
    return [path, sidecar]
