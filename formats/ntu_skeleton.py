"""Kinect v2 / NTU RGB+D `.skeleton` files as plain records: the parser and the writer.  No adapter
logic here (body tracks, the noisy-body filter, levelling and labels are the NTU adapter's, in
`animgan.adapters.ntu`).

Layout (shahroudy/NTURGB-D, Matlab/read_skeleton_file.m): numFrames; per frame numBodies; per
body a 10-field info line (bodyID first, a 64-bit tracking id kept as a string), numJoints (25)
and 25 joint lines of 12 fields (x y z in camera metres, depth and colour pixels, orientation
w x y z, trackingState 0/1/2).  The file is classified line by line on its byte array and every
number is converted in one `np.fromstring` call; the structure is then checked with array
arithmetic, so no Python loop runs per joint or per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FPS = 30.0  # Kinect v2 skeleton stream
N_JOINTS = 25
JOINT_FIELDS = 12
BODY_FIELDS = 10
MAX_FRAMES = 1_000_000  # about 9 hours at 30 fps
MAX_BODIES = 6  # Kinect v2 tracks at most six bodies at once
MAX_COORD_M = 100.0  # the sensor sees to about 8 m: a joint 100 m away is corrupt data

KINECT_JOINTS: tuple[str, ...] = (
    "SpineBase",
    "SpineMid",
    "Neck",
    "Head",
    "ShoulderLeft",
    "ElbowLeft",
    "WristLeft",
    "HandLeft",
    "ShoulderRight",
    "ElbowRight",
    "WristRight",
    "HandRight",
    "HipLeft",
    "KneeLeft",
    "AnkleLeft",
    "FootLeft",
    "HipRight",
    "KneeRight",
    "AnkleRight",
    "FootRight",
    "SpineShoulder",
    "HandTipLeft",
    "ThumbLeft",
    "HandTipRight",
    "ThumbRight",
)
K = {n: i for i, n in enumerate(KINECT_JOINTS)}


class NtuFormatError(ValueError):
    pass


# ---------------------------------------------------------------------------------------- parse
@dataclass
class Skeleton:
    """A parsed file, one row per body block (a body in one frame), in file order."""

    n_frames: int
    body_ids: np.ndarray  # (B,) str: Kinect tracking ids
    frames: np.ndarray  # (B,) int: frame index of each block
    body_info: np.ndarray  # (B, 9) float: body-line fields 2..10
    joints: np.ndarray  # (B, 25, 12) float


def parse(text: str) -> Skeleton:
    """Parse `.skeleton` text.  Raises NtuFormatError with a precise reason."""
    data = np.frombuffer(text.encode("utf-8"), dtype=np.uint8)
    ws = (data == 32) | ((data >= 9) & (data <= 13))  # C isspace, as np.fromstring uses
    padded = np.ones(len(ws) + 2, dtype=bool)
    padded[1:-1] = ws
    edge = np.flatnonzero(padded[1:] != padded[:-1])  # token starts and ends, alternating
    if edge.size == 0:
        raise NtuFormatError("no data (empty file)")
    starts, ends = edge[::2], edge[1::2]
    line_of_tok = np.searchsorted(np.flatnonzero(data == 10), starts)
    # Non-blank lines: their file line number, first token and token count.
    first_tok = np.flatnonzero(np.concatenate([[True], line_of_tok[1:] != line_of_tok[:-1]]))
    src_line = line_of_tok[first_tok]
    n_tok = np.diff(np.append(first_tok, len(starts)))
    n_lines = len(src_line)

    def where(k: int) -> str:
        return f"line {int(src_line[k]) + 1}"

    if n_tok[0] != 1:
        raise NtuFormatError(f"{where(0)}: expected the frame count alone, found {n_tok[0]} fields")
    try:
        n_frames = int(text[starts[0] : ends[0]]) if text.isascii() else int(data[starts[0] : ends[0]].tobytes())
    except ValueError:
        raise NtuFormatError(
            f"{where(0)}: frame count {data[starts[0] : ends[0]].tobytes()[:40]!r} is not an integer"
        ) from None
    # Each frame needs at least its body-count line, two bytes: a larger count is a lie.
    if not 0 <= n_frames <= min(MAX_FRAMES, len(data) // 2):
        raise NtuFormatError(f"frame count {n_frames} is impossible for a {len(data)}-byte file (limit {MAX_FRAMES})")
    bad = np.flatnonzero((n_tok != 1) & (n_tok != BODY_FIELDS) & (n_tok != JOINT_FIELDS))
    if bad.size:
        k = int(bad[0])
        hint = " (truncated file?)" if k == n_lines - 1 else ""
        raise NtuFormatError(
            f"{where(k)} has {n_tok[k]} fields; a count line has 1, a body line "
            f"{BODY_FIELDS}, a joint line {JOINT_FIELDS}{hint}"
        )

    values = _numbers(text, data, starts, ends, line_of_tok)
    body = np.flatnonzero(n_tok == BODY_FIELDS)
    if body.size and body[-1] + 1 >= n_lines:
        raise NtuFormatError(f"{where(int(body[-1]))}: file ends after a body line (truncated?)")
    nj_line = body + 1
    if (n_tok[nj_line] != 1).any():
        k = int(nj_line[n_tok[nj_line] != 1][0])
        raise NtuFormatError(f"{where(k)}: expected the joint count after a body line")
    n_joints = values[first_tok[nj_line]]
    if (n_joints != N_JOINTS).any():
        k = int(np.argmax(n_joints != N_JOINTS))
        raise NtuFormatError(
            f"{where(int(nj_line[k]))}: body has {n_joints[k]:g} joints; Kinect v2 bodies have {N_JOINTS}"
        )
    is_joint = np.concatenate([[0], np.cumsum(n_tok == JOINT_FIELDS)])
    block_end = body + 2 + N_JOINTS
    if body.size and block_end[-1] > n_lines:
        raise NtuFormatError(
            f"{where(int(body[-1]))}: the last body has "
            f"{n_lines - int(body[-1]) - 2} of {N_JOINTS} joint lines (truncated file?)"
        )
    short = is_joint[block_end] - is_joint[body + 2] != N_JOINTS
    if short.any():
        k = int(body[short][0])
        raise NtuFormatError(
            f"{where(k)}: body has {is_joint[block_end[short][0]] - is_joint[k + 2]} "
            f"joint lines before the next count or body line, expected {N_JOINTS}"
        )
    if is_joint[-1] != N_JOINTS * body.size:
        inside = np.zeros(n_lines + 1, dtype=np.int32)
        np.add.at(inside, body + 2, 1)
        np.add.at(inside, block_end, -1)
        stray = np.flatnonzero((n_tok == JOINT_FIELDS) & (np.cumsum(inside)[:-1] == 0))
        raise NtuFormatError(f"{where(int(stray[0]))}: joint line outside a body block")

    count_line = np.flatnonzero(n_tok == 1)
    header = np.setdiff1d(count_line[1:], nj_line, assume_unique=True)
    if header.size != n_frames:
        raise NtuFormatError(f"header says {n_frames} frames, the file has {header.size} (truncated file?)")
    if n_frames == 0:
        raise NtuFormatError("the file has no frames")
    if header[0] != 1:
        raise NtuFormatError(f"{where(1)}: expected the first frame's body count")
    n_bodies = values[first_tok[header]]
    if (n_bodies != np.round(n_bodies)).any() or (n_bodies < 0).any() or (n_bodies > MAX_BODIES).any():
        k = int(np.argmax((n_bodies != np.round(n_bodies)) | (n_bodies < 0) | (n_bodies > MAX_BODIES)))
        raise NtuFormatError(
            f"{where(int(header[k]))}: frame {k} has body count {n_bodies[k]:g} (Kinect v2 tracks 0 to {MAX_BODIES})"
        )
    found = np.diff(np.searchsorted(body, np.concatenate([header, [n_lines]])))
    wrong = found != n_bodies
    if wrong.any():
        k = int(np.argmax(wrong))
        raise NtuFormatError(f"{where(int(header[k]))}: frame {k} says {n_bodies[k]:g} bodies, {found[k]} follow")
    if body.size == 0:
        raise NtuFormatError(f"no bodies in any of the {n_frames} frames")

    frame_of = np.searchsorted(header, body) - 1
    joint_tok = first_tok[(body[:, None] + 2 + np.arange(N_JOINTS)).ravel()]
    joints = values[joint_tok[:, None] + np.arange(JOINT_FIELDS)].reshape(-1, N_JOINTS, JOINT_FIELDS)
    body_tok = first_tok[body]
    info = values[body_tok[:, None] + np.arange(1, BODY_FIELDS)]
    state = joints[..., 11]
    if not np.isin(state, (0.0, 1.0, 2.0)).all():
        b, j = np.argwhere(~np.isin(state, (0.0, 1.0, 2.0)))[0]
        raise NtuFormatError(
            f"{where(int(body[b]) + 2 + int(j))}: joint trackingState {state[b, j]:g} (expected 0, 1 or 2)"
        )
    far = ~(np.abs(joints[..., :3]) <= MAX_COORD_M)
    if far.any():  # corrupt numbers: they would overflow the retargeting's geometry
        b, j = np.argwhere(far.any(axis=-1))[0]
        raise NtuFormatError(
            f"{where(int(body[b]) + 2 + int(j))}: joint position over {MAX_COORD_M:g} m from the camera (corrupt data)"
        )
    return Skeleton(
        n_frames,
        _body_ids(data, starts[body_tok], ends[body_tok], src_line[body]),
        frame_of.astype(np.int64),
        info,
        joints,
    )


def _numbers(text: str, data: np.ndarray, starts: np.ndarray, ends: np.ndarray, line_of_tok: np.ndarray) -> np.ndarray:
    """Every token as float64, in one C call; the first bad token is located only on failure."""
    try:
        values = np.fromstring(text, sep=" ") if text.isascii() else None
    except ValueError:
        values = None
    if values is not None and len(values) == len(starts) and np.isfinite(values).all():
        return values
    for k, (a, b) in enumerate(zip(starts, ends)):  # error path only
        tok = data[a:b].tobytes()
        try:
            v = float(tok)
        except ValueError:
            raise NtuFormatError(f"line {int(line_of_tok[k]) + 1}: {tok[:40]!r} is not a number") from None
        if not np.isfinite(v):
            raise NtuFormatError(f"line {int(line_of_tok[k]) + 1}: non-finite value {tok[:40]!r}")
    raise NtuFormatError("a token is not a plain decimal number (underscores, odd notation?)")


def _body_ids(data: np.ndarray, a: np.ndarray, b: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """The bodyID token of each body line as a digit string (64-bit ids do not fit float64)."""
    width = int((b - a).max())
    if width > 20:
        k = int(np.argmax(b - a))
        raise NtuFormatError(f"line {int(lines[k]) + 1}: bodyID of {width} characters (a 64-bit id has <= 20)")
    idx = a[:, None] + np.arange(width)
    chars = np.where(idx < b[:, None], data[np.minimum(idx, len(data) - 1)], 0).astype(np.uint8)
    digit = (chars >= 48) & (chars <= 57)
    ok = (digit | (idx >= b[:, None])).all(axis=1)
    if not ok.all():
        k = int(np.argmin(ok))
        raise NtuFormatError(f"line {int(lines[k]) + 1}: bodyID is not an unsigned integer")
    return np.ascontiguousarray(chars).view(f"S{width}").ravel().astype(str)


# --------------------------------------------------------------------------------------- write
# Kinect v2 pixel projections, fitted (least squares, rms 0.06 px depth, 1 px colour) on
# S001C001P001R001A001: u = cx + f x / z, v = cy - f y / z (the images are mirrored).
DEPTH_PROJ = (366.43, 256.34, -366.52, 208.49)
COLOR_PROJ = (1048.0, 976.4, -1056.4, 567.3)


@dataclass
class KinectBody:
    """One body to write: camera-space joints over the frames it is seen in."""

    body_id: str
    frames: np.ndarray  # (n,) frame indices
    xyz: np.ndarray  # (n, 25, 3) metres, camera space
    state: np.ndarray | None = None  # (n, 25) trackingState; 2 (tracked) by default


def format_skeleton(n_frames: int, bodies: list[KinectBody]) -> str:
    """NTU `.skeleton` text for bodies on a common frame axis (7 significant digits, as NTU's)."""
    blocks = []  # (frame, order, text)
    for order, b in enumerate(bodies):
        xyz = np.asarray(b.xyz, dtype=np.float64).reshape(-1, N_JOINTS, 3)
        frames = np.asarray(b.frames).tolist()
        if len(frames) != len(xyz) or (frames and not 0 <= min(frames) <= max(frames) < n_frames):
            raise ValueError(f"body {b.body_id}: frames do not match its joints or the frame count")
        x, y, z = xyz[..., 0], xyz[..., 1], np.maximum(xyz[..., 2], 1e-3)
        state = np.full(x.shape, 2.0) if b.state is None else np.asarray(b.state, dtype=np.float64)
        one, zero = np.ones_like(x), np.zeros_like(x)
        vals = np.stack(
            [
                x,
                y,
                xyz[..., 2],
                DEPTH_PROJ[1] + DEPTH_PROJ[0] * x / z,
                DEPTH_PROJ[3] + DEPTH_PROJ[2] * y / z,
                COLOR_PROJ[1] + COLOR_PROJ[0] * x / z,
                COLOR_PROJ[3] + COLOR_PROJ[2] * y / z,
                one,
                zero,
                zero,
                zero,
                state,
            ],
            axis=-1,
        )  # orientation: identity
        head = f"{b.body_id} 0 1 1 1 1 0 0 0 2\n{N_JOINTS}\n"
        row = " ".join(["%.7g"] * (JOINT_FIELDS - 1)) + " %d\n"
        block = head + row * N_JOINTS
        # one C-level formatting call per body block, not per number
        for f, v in zip(frames, vals.reshape(len(frames), -1).tolist()):
            blocks.append((f, order, block % tuple(v)))
    blocks.sort(key=lambda t: (t[0], t[1]))
    counts = np.bincount(np.array([f for f, _, _ in blocks], dtype=np.int64), minlength=n_frames)
    starts = np.concatenate([[0], np.cumsum(counts)])
    texts = [t for _, _, t in blocks]
    return f"{n_frames}\n" + "".join(
        f"{counts[f]}\n" + "".join(texts[starts[f] : starts[f + 1]]) for f in range(n_frames)
    )
