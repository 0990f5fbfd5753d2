"""Kinect v2 / NTU RGB+D 60 & 120 `.skeleton` files: parser, noisy-body filter, writer, adapter.

Layout (shahroudy/NTURGB-D, Matlab/read_skeleton_file.m): numFrames; per frame numBodies; per
body a 10-field info line (bodyID first, a 64-bit tracking id kept as a string), numJoints (25)
and 25 joint lines of 12 fields (x y z in camera metres, depth and colour pixels, orientation
w x y z, trackingState 0/1/2).  The file is classified line by line on its byte array and every
number is converted in one `np.fromstring` call; the structure is then checked with array
arithmetic, so no Python loop runs per joint or per frame.

Each bodyID is its own track.  Ghost bodies (chairs, reflections, passers-by) are removed with
the rules of SGN / View-Adaptive (microsoft/SGN, data/ntu/get_raw_denoised_data.py), each drop
reported with its rule.  Kinect camera space is right-handed and Y-up already (the person's
left is -X when they face the sensor, as on the public sample), but the camera is pitched (18
degrees down on the public sample), so each file is turned about the camera's X axis until the
bodies' standing axis is vertical; facing and floor height are left to the retargeting stage.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterator

import numpy as np

from animgan.adapters.base import Adapter, AdapterError, Source, read_source, register
from animgan.core.motion import Provenance, Take
from animgan.ops import clips as clipops
from animgan.ops import resample, retarget
from animgan.ops.retarget import (  # the canonical Spine/Chest along hips -> neck
    CHEST_FRACTION,
    SPINE_FRACTION,
    along_chain,
)

FPS = 30.0  # Kinect v2 skeleton stream
N_JOINTS = 25
JOINT_FIELDS = 12
BODY_FIELDS = 10
MAX_BYTES = 512 * 1024**2  # NTU files are < 2 MB; refuse anything far larger before reading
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

# Canonical body point <- Kinect joint.  SpineShoulder is the neck base (canonical Neck); Kinect's
# Neck joint sits at the top of the cervical spine (canonical Head joint); Kinect's Head is the
# head centre, on the head's axis, so it stands in for HeadTop (only its direction is used).
# HandLeft (palm centre) gives the hand's direction; hand tips and thumbs are dropped (noisy, and
# the thumb-derived palm normal was not verified against anything), as are clavicles, which
# Kinect does not track: the retargeting stage places them at its rest offset.
POINT_JOINTS: dict[str, str] = {
    "Hips": "SpineBase",
    "Neck": "SpineShoulder",
    "Head": "Neck",
    "HeadTop": "Head",
    **{
        f"{s}{c}": f"{k}{s}"
        for s in ("Left", "Right")
        for c, k in (
            ("Arm", "Shoulder"),
            ("ForeArm", "Elbow"),
            ("Hand", "Wrist"),
            ("HandEnd", "Hand"),
            ("UpLeg", "Hip"),
            ("Leg", "Knee"),
            ("Foot", "Ankle"),
            ("ToeBase", "Foot"),
        )
    },
}
SPINE_CHAIN = ("SpineBase", "SpineMid", "SpineShoulder")

# Noisy-body filter (microsoft/SGN, data/ntu/get_raw_denoised_data.py).
NOISE_LEN_FRAMES = 11  # rule "length": a bodyID seen in <= 11 frames is noise
SPREAD_WIDTH_RATIO = 0.8  # a frame is noisy when x-spread > 0.8 * y-spread (wider than tall)
SPREAD_NOISY_RATIO = 0.69754  # rule "spread": drop a bodyID with >= this fraction of noisy frames
MAX_ACTORS = 2

# Cross-subject training performers: NTU120's 53 (Liu et al., TPAMI 2020); its first 20 are
# NTU60's X-Sub list (docs/formats.md#ntu-cross-subject), so one list serves both benchmarks.
XSUB_TRAIN = frozenset(
    (
        1,
        2,
        4,
        5,
        8,
        9,
        13,
        14,
        15,
        16,
        17,
        18,
        19,
        25,
        27,
        28,
        31,
        34,
        35,
        38,
        45,
        46,
        47,
        49,
        50,
        52,
        53,
        54,
        55,
        56,
        57,
        58,
        59,
        70,
        74,
        78,
        80,
        81,
        82,
        83,
        84,
        85,
        86,
        89,
        91,
        92,
        93,
        94,
        95,
        97,
        98,
        100,
        103,
    )
)
MUTUAL = frozenset(range(50, 61)) | frozenset(range(106, 121))
NAME_RE = re.compile(r"S(\d{3})C(\d{3})P(\d{3})R(\d{3})A(\d{3})")
SAMPLE_SETUP = 901  # setup number animgan's own sample files use (NTU has S001-S032)

# A1-A120 from shahroudy/NTURGB-D README.md (trailing period dropped, apostrophes made ASCII).
ACTIONS: tuple[str, ...] = (
    "drink water",
    "eat meal/snack",
    "brushing teeth",
    "brushing hair",
    "drop",
    "pickup",
    "throw",
    "sitting down",
    "standing up (from sitting position)",
    "clapping",
    "reading",
    "writing",
    "tear up paper",
    "wear jacket",
    "take off jacket",
    "wear a shoe",
    "take off a shoe",
    "wear on glasses",
    "take off glasses",
    "put on a hat/cap",
    "take off a hat/cap",
    "cheer up",
    "hand waving",
    "kicking something",
    "reach into pocket",
    "hopping (one foot jumping)",
    "jump up",
    "make a phone call/answer phone",
    "playing with phone/tablet",
    "typing on a keyboard",
    "pointing to something with finger",
    "taking a selfie",
    "check time (from watch)",
    "rub two hands together",
    "nod head/bow",
    "shake head",
    "wipe face",
    "salute",
    "put the palms together",
    "cross hands in front (say stop)",
    "sneeze/cough",
    "staggering",
    "falling",
    "touch head (headache)",
    "touch chest (stomachache/heart pain)",
    "touch back (backache)",
    "touch neck (neckache)",
    "nausea or vomiting condition",
    "use a fan (with hand or paper)/feeling warm",
    "punching/slapping other person",
    "kicking other person",
    "pushing other person",
    "pat on back of other person",
    "point finger at the other person",
    "hugging other person",
    "giving something to other person",
    "touch other person's pocket",
    "handshaking",
    "walking towards each other",
    "walking apart from each other",
    "put on headphone",
    "take off headphone",
    "shoot at the basket",
    "bounce ball",
    "tennis bat swing",
    "juggling table tennis balls",
    "hush (quite)",
    "flick hair",
    "thumb up",
    "thumb down",
    "make ok sign",
    "make victory sign",
    "staple book",
    "counting money",
    "cutting nails",
    "cutting paper (using scissors)",
    "snapping fingers",
    "open bottle",
    "sniff (smell)",
    "squat down",
    "toss a coin",
    "fold paper",
    "ball up paper",
    "play magic cube",
    "apply cream on face",
    "apply cream on hand back",
    "put on bag",
    "take off bag",
    "put something into a bag",
    "take something out of a bag",
    "open a box",
    "move heavy objects",
    "shake fist",
    "throw up cap/hat",
    "hands up (both hands)",
    "cross arms",
    "arm circles",
    "arm swings",
    "running on the spot",
    "butt kicks (kick backward)",
    "cross toe touch",
    "side kick",
    "yawn",
    "stretch oneself",
    "blow nose",
    "hit other person with something",
    "wield knife towards other person",
    "knock over other person (hit with body)",
    "grab other person's stuff",
    "shoot at other person with a gun",
    "step on foot",
    "high-five",
    "cheers and drink",
    "carry something with other person",
    "take a photo of other person",
    "follow other person",
    "whisper in other person's ear",
    "exchange things with other person",
    "support somebody with hand",
    "finger-guessing game (playing rock-paper-scissors)",
)


class NtuFormatError(ValueError):
    pass


@lru_cache(maxsize=1)
def missing_skeletons() -> frozenset[str]:
    """The 535 NTU120 sample names NTU lists as having missing or incomplete skeletons."""
    text = (Path(__file__).with_name("ntu_missing_skeletons.txt")).read_text(encoding="ascii")
    return frozenset(ln.strip() for ln in text.splitlines() if ln.startswith("S"))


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


def read(path: str | Path) -> Skeleton:
    return parse_source(read_source(path, limit=MAX_BYTES))


def parse_source(src: Source) -> Skeleton:
    try:
        return parse(src.text())
    except NtuFormatError as e:
        raise AdapterError(src.path, f"NTU skeleton: {e}") from None


# --------------------------------------------------------------------------------------- bodies
@dataclass
class Body:
    """One tracking id over the frames it is seen in."""

    body_id: str
    frames: np.ndarray  # (n,) increasing frame indices
    xyz: np.ndarray  # (n, 25, 3) camera space, metres
    state: np.ndarray  # (n, 25) 0 not tracked, 1 inferred, 2 tracked
    motion: float  # sum over x, y, z of the variance of all its joint coordinates

    @property
    def span(self) -> tuple[int, int]:
        return int(self.frames[0]), int(self.frames[-1])


@dataclass
class Dropped:
    body: Body
    rule: str
    detail: str

    def message(self) -> str:
        a, b = self.body.span
        return (
            f"NTU noise filter dropped body {self.body.body_id} (frames {a}-{b}, "
            f"{len(self.body.frames)} present) by the {self.rule} rule: {self.detail}"
        )


def _motion(xyz: np.ndarray) -> float:
    return float(np.sum(np.var(xyz.reshape(-1, 3), axis=0)))


def group_bodies(skel: Skeleton) -> tuple[list[Body], list[str]]:
    """Blocks -> bodies by tracking id, in order of first appearance."""
    warnings: list[str] = []
    ids, first, inverse = np.unique(skel.body_ids, return_index=True, return_inverse=True)
    # A tracking id twice in one frame is corrupt: keep its first block there.
    key = inverse.astype(np.int64) * (skel.n_frames + 1) + skel.frames
    _, keep = np.unique(key, return_index=True)
    if len(keep) < len(key):
        warnings.append(f"{len(key) - len(keep)} repeated body block(s) (same bodyID twice in a frame) ignored")
    keep = np.sort(keep)
    bodies = []
    for u in np.argsort(first):  # one iteration per person, not per frame
        rows = keep[inverse[keep] == u]
        xyz = skel.joints[rows, :, :3]
        bodies.append(Body(str(ids[u]), skel.frames[rows], xyz, skel.joints[rows, :, 11].astype(np.int8), _motion(xyz)))
    return bodies, warnings


def denoise(bodies: list[Body]) -> tuple[list[tuple[Body, int]], list[Dropped]]:
    """SGN's filter: length rule, spread rule, then motion ranking into at most two actors.

    Returns the kept bodies with their actor number (1 = most motion) and the dropped ones.  A
    file with one body is never filtered (as in SGN).  Unlike SGN's placeholder interval [0, 0],
    actor 2 starts with no span, so the first body overlapping actor 1 becomes actor 2."""
    if len(bodies) <= 1:
        return [(b, 1) for b in bodies], []
    dropped = [
        Dropped(b, "length", f"present in {len(b.frames)} <= {NOISE_LEN_FRAMES} frames")
        for b in bodies
        if len(b.frames) <= NOISE_LEN_FRAMES
    ]
    alive = [b for b in bodies if len(b.frames) > NOISE_LEN_FRAMES]
    if len(alive) > 1:
        for b in list(alive):
            if len(alive) == 1:
                break
            width = np.ptp(b.xyz[..., 0], axis=1)
            height = np.ptp(b.xyz[..., 1], axis=1)
            noisy = width > SPREAD_WIDTH_RATIO * height
            ratio = float(noisy.mean())
            if ratio >= SPREAD_NOISY_RATIO:
                alive.remove(b)
                dropped.append(
                    Dropped(
                        b,
                        "spread",
                        f"{ratio:.0%} of its frames are wider than tall "
                        f"(x-spread > {SPREAD_WIDTH_RATIO} y-spread; limit {SPREAD_NOISY_RATIO})",
                    )
                )
            elif ratio > 0:
                b.motion = min(b.motion, _motion(b.xyz[~noisy]))
    ranked = sorted(alive, key=lambda b: -b.motion)
    kept: list[tuple[Body, int]] = []
    spans: list[list[int]] = []
    for rank, b in enumerate(ranked):
        s, e = b.span
        for actor, span in enumerate(spans, start=1):
            if min(span[1], e) - max(span[0], s) <= 0:  # SGN's no-overlap test
                span[0], span[1] = min(span[0], s), max(span[1], e)
                kept.append((b, actor))
                break
        else:
            if len(spans) < MAX_ACTORS:
                spans.append([s, e])
                kept.append((b, len(spans)))
            else:
                dropped.append(
                    Dropped(
                        b,
                        "motion-rank",
                        f"motion rank {rank + 1} overlaps both actors' frame spans (at most two actors are kept)",
                    )
                )
    return kept, dropped


# ------------------------------------------------------------------------------------ geometry
def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, np.nan)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(_unit(a) * _unit(b), axis=-1), -1, 1)))


STANDING_MAX_DEG = 20.0  # knee and hip bend below which a frame counts as standing
MIN_STANDING_FRAMES = 15  # half a second
MAX_TILT_DEG = 40.0  # NTU cameras are pitched far less: a larger estimate is a posture


def estimate_up(bodies: list[Body]) -> tuple[np.ndarray, str]:
    """Gravity's up in camera space, from the bodies, and how it was found.

    In standing frames (straight knees, trunk in line with the legs) the ankles -> neck-base line
    is vertical; without enough of them the trunk (spine base -> neck base) is used."""
    xyz = np.concatenate([np.where((b.state > 0)[..., None], b.xyz, np.nan) for b in bodies])
    ankles = 0.5 * (xyz[:, K["AnkleLeft"]] + xyz[:, K["AnkleRight"]])
    trunk = xyz[:, K["SpineShoulder"]] - xyz[:, K["SpineBase"]]
    legs = xyz[:, K["SpineBase"]] - ankles
    bend = [
        _angle(xyz[:, K[f"Knee{s}"]] - xyz[:, K[f"Hip{s}"]], xyz[:, K[f"Ankle{s}"]] - xyz[:, K[f"Knee{s}"]])
        for s in ("Left", "Right")
    ] + [_angle(trunk, legs)]
    standing = np.all(np.stack(bend) < STANDING_MAX_DEG, axis=0)
    if standing.sum() >= MIN_STANDING_FRAMES:
        cues, how = _unit(xyz[standing, K["SpineShoulder"]] - ankles[standing]), "standing-frames"
    else:
        cues, how = _unit(trunk), "trunk"
    cues = cues[np.isfinite(cues).all(axis=1)]
    if len(cues) == 0:
        return np.array([0.0, 1.0, 0.0]), "none"
    up = np.median(cues, axis=0)
    return up / np.linalg.norm(up), how


def camera_to_world(up: np.ndarray) -> tuple[np.ndarray, float]:
    """Undo the camera's pitch: the rotation about the camera's X axis that brings `up` into the
    Y-X plane, and its angle in degrees.  Roll is left alone: the sensors stand on level tripods,
    and a sideways component of `up` is the person's lean, not the camera's."""
    pitch = float(np.arctan2(-up[2], up[1]))
    c, s = np.cos(pitch), np.sin(pitch)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]), float(np.degrees(pitch))


def body_points(xyz: np.ndarray) -> dict[str, np.ndarray]:
    """Canonical body points from Kinect joints (F, 25, 3), already in world axes."""
    pts = {name: xyz[:, K[joint]] for name, joint in POINT_JOINTS.items()}
    chain = [xyz[:, K[j]] for j in SPINE_CHAIN]
    pts["Spine"] = along_chain(chain, SPINE_FRACTION)
    pts["Chest"] = along_chain(chain, CHEST_FRACTION)
    return pts


# ------------------------------------------------------------------------------------- labels
def labels_for(path: Path) -> dict:
    """Labels and ids from the SsssCcccPpppRrrrAaaa file name."""
    out: dict = {"dataset": "kinect-v2", "label": None, "subject": None, "meta": {}, "mutual": False, "warnings": []}
    m = NAME_RE.match(path.stem)
    if m is None:
        out["warnings"].append(f"file name {path.name} is not NTU's SsssCcccPpppRrrrAaaa: no labels")
        return out
    setup, camera, performer, replication, action = map(int, m.groups())
    meta = {
        "setup": setup,
        "camera": camera,
        "performer": performer,
        "replication": replication,
        "action": action,
        "action_code": f"A{action:03d}",
        "ntu_name": m.group(0),
    }
    if setup == SAMPLE_SETUP:
        out["dataset"] = "animgan-sample"
    elif 1 <= setup <= 32:
        # NTU120 contains NTU60 (S001-S017, A001-A060): one data set name for a file in both releases.
        out["dataset"] = "ntu-rgbd-120"
        meta["in_ntu60"] = setup <= 17 and action <= 60
        meta["xsub_split"] = "train" if performer in XSUB_TRAIN else "test"
        meta["xset_split"] = "train" if setup % 2 == 0 else "test"
        meta["xview_split"] = "train" if camera in (2, 3) else "test"
    else:
        out["warnings"].append(f"setup S{setup:03d} is outside NTU's S001-S032")
    if 1 <= action <= len(ACTIONS):
        out["label"] = ACTIONS[action - 1]
    else:
        out["warnings"].append(f"action A{action:03d} is outside NTU's A001-A120: no label")
    out["subject"] = f"P{performer:03d}"
    out["mutual"] = action in MUTUAL
    out["meta"] = meta
    return out


# ------------------------------------------------------------------------------------- adapter
def _rule_summary(dropped: list[Dropped]) -> str:
    return "; ".join(d.message() for d in dropped)


def read_takes(path: str | Path, **_: object) -> Iterator[Take]:
    """The adapter entry point: one `.skeleton` file -> one take per kept body and gap-free stretch."""
    path = Path(path)
    m = NAME_RE.match(path.stem)
    if m and m.group(0) in missing_skeletons():
        raise AdapterError(
            path,
            f"listed in NTU's missing-skeleton samples ({m.group(0)}: missing or "
            "incomplete skeleton data, to be ignored per the NTU README)",
        )
    src = read_source(path, limit=MAX_BYTES)
    skel, sha = parse_source(src), src.sha256
    del src
    bodies, warnings = group_bodies(skel)
    kept, dropped = denoise(bodies)
    if not kept:
        raise AdapterError(path, f"every body was dropped as noise: {_rule_summary(dropped)}")
    warnings += [d.message() for d in dropped]
    lab = labels_for(path)
    warnings += lab["warnings"]
    up, how = estimate_up([b for b, _ in kept])
    R, tilt = camera_to_world(up)
    if abs(tilt) > MAX_TILT_DEG:
        warnings.append(
            f"up estimate {tilt:.0f} degrees from the camera's Y ({how}) is not a camera pitch; camera axes kept"
        )
        R, how, tilt = np.eye(3), "camera", 0.0
    # the shortest stretch the clip stage accepts: MIN_FRAMES output frames at 5 fps
    min_span = int(np.ceil((clipops.MIN_FRAMES - 1) / resample.TARGET_FPS * FPS - 1e-9))
    takes: list[tuple[Body, int, int, int]] = []
    for b, actor in sorted(kept, key=lambda x: (x[1], x[0].span[0])):
        f0, f1 = b.span
        n = f1 - f0 + 1
        req = [K[POINT_JOINTS[p]] for p in retarget.REQUIRED]
        usable = np.zeros(n, dtype=bool)
        usable[b.frames - f0] = (b.state[:, req] > 0).all(axis=1)
        for a, z in clipops.present_runs(usable, np.arange(f0, f1 + 1) / FPS):
            if z - a - 1 < min_span:
                warnings.append(f"body {b.body_id}: frames {f0 + a}-{f0 + z - 1} too short for a clip, skipped")
                continue
            takes.append((b, actor, f0 + a, f0 + z))
    if not takes:
        raise AdapterError(
            path,
            f"no body has a stretch of tracked frames long enough for a clip ({min_span + 1} frames at {FPS:g} fps)",
        )
    group = path.stem if lab["mutual"] else None  # the people (and pieces) of one interaction
    for track, (b, actor, a, z) in enumerate(takes):
        yield _take(
            path,
            sha,
            b,
            actor,
            a,
            z,
            R,
            track,
            group,
            lab,
            warnings,
            {
                "up_estimate": how,
                "camera_pitch_deg": round(tilt, 3),
                "bodies_in_file": len(bodies),
                "source_frames": skel.n_frames,
                "dropped_bodies": [{"body_id": d.body.body_id, "rule": d.rule} for d in dropped],
            },
        )


def _take(
    path: Path,
    sha: str,
    b: Body,
    actor: int,
    a: int,
    z: int,
    R: np.ndarray,
    track: int,
    group: str | None,
    lab: dict,
    warnings: list[str],
    file_meta: dict,
) -> Take:
    n = z - a
    rows = (b.frames >= a) & (b.frames < z)
    xyz = np.full((n, N_JOINTS, 3), np.nan)
    state = b.state[rows]
    # Not-tracked joints are unknown (NaN); inferred ones are kept and counted below.
    xyz[b.frames[rows] - a] = np.where((state > 0)[..., None], b.xyz[rows], np.nan) @ R.T
    pts = body_points(xyz)
    times = np.arange(a, z) / FPS
    dropped_points = []
    for name in list(pts):
        if name in retarget.REQUIRED:
            continue
        # An optional point with a gap the shared filler cannot bridge is left to retargeting.
        if np.isnan(clipops.fill_gaps(pts[name], times)).any():
            dropped_points.append(name)
            del pts[name]
    inferred = state == 1
    meta = {
        **lab["meta"],
        **file_meta,
        "body_id": b.body_id,
        "actor": actor,
        "start_frame": a,
        "end_frame": z - 1,
        "frames_present": int(rows.sum()),
        "inferred_fraction": round(float(inferred.mean()), 4),
        "inferred_joints": int(inferred.sum()),
        "not_tracked_joints": int((state == 0).sum()),
        "inferred_fraction_by_point": {p: round(float(inferred[:, K[j]].mean()), 4) for p, j in POINT_JOINTS.items()},
        "dropped_points": dropped_points,
        "joints": dict(
            POINT_JOINTS, Spine="SpineBase-SpineMid-SpineShoulder", Chest="SpineBase-SpineMid-SpineShoulder"
        ),
    }
    prov = Provenance(
        source="ntu",
        dataset=lab["dataset"],
        source_path=str(path),
        source_sha256=sha,
        label=lab["label"],
        subject=lab["subject"],
        tags=["mutual"] if lab["mutual"] else [],
        meta=meta,
        track=track,
        group_id=group,
    )
    return Take(points=pts, times=times, source_fps=FPS, provenance=prov, warnings=list(warnings))


ADAPTER = register(Adapter(name="ntu", extensions=(".skeleton",), read=read_takes, companions=lambda path: []))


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


def canonical_to_kinect(points: dict[str, np.ndarray], thumb_side: dict[str, np.ndarray]) -> np.ndarray:
    """Kinect joints (T, 25, 3) from canonical body points (world, Y up): the inverse of the
    mapping above, with the joints canonical skeletons lack synthesised along their bones."""
    T = len(points["Hips"])
    out = np.zeros((T, N_JOINTS, 3))
    for name, joint in POINT_JOINTS.items():
        if name in ("HeadTop", "LeftHandEnd", "RightHandEnd"):
            continue
        out[:, K[joint]] = points[name]
    chain = [points[n] for n in ("Hips", "Spine", "Chest", "Neck")]
    out[:, K["SpineMid"]] = along_chain(chain, 0.5)
    out[:, K["Head"]] = points["Head"] + 0.5 * (points["HeadTop"] - points["Head"])  # head centre
    for s in ("Left", "Right"):
        wrist, end = points[f"{s}Hand"], points[f"{s}HandEnd"]
        out[:, K[f"Hand{s}"]] = wrist + 0.5 * (end - wrist)  # palm centre
        out[:, K[f"HandTip{s}"]] = end
        out[:, K[f"Thumb{s}"]] = wrist + 0.35 * (end - wrist) + 0.04 * thumb_side[s]
    return out
