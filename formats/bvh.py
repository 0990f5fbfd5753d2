"""BVH files as plain records: the reader (full grammar) and the writer.  No adapter logic here
(labels, units, rig mapping and retargeting are the BVH adapter's, in `animgan.adapters.bvh`);
forward kinematics over a `Bvh` is `animgan.ops.bvh_kinematics`.

Grammar handled: any of the six Euler orders per joint (they may differ within a file), 0, 3 or 6
channels on any joint, End Sites, tabs, CRLF, odd spacing, several ROOTs.  The motion block is
parsed by Arrow's kernels (numpy's where Arrow refuses) over chunks of text.  Rotations compose in the listed channel order
(intrinsic): `Zrotation Xrotation Yrotation` is R = Rz Rx Ry.
"""

from __future__ import annotations

import functools
import io
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from animgan.core import limits
from animgan.core.files import atomic_write_text

MAX_VALUES = 400_000_000  # frames x channels, checked before allocating
MAX_JOINTS = 4096
# channel name (lower case) -> rotation axis / position component
ROTATION_CHANNELS = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
POSITION_CHANNELS = {"xposition": 0, "yposition": 1, "zposition": 2}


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
        raise BvhFormatError(
            f"motion data ends mid-frame: {count} values is not a multiple of {n_ch} channels (truncated file?)"
        )
    found = count // n_ch
    if found < frames:
        raise BvhFormatError(f"truncated: header says {frames} frames, file has {found}")
    motion = values.reshape(frames, n_ch)
    if not np.isfinite(motion).all():
        bad = int(np.argwhere(~np.isfinite(motion))[0, 0])
        raise BvhFormatError(f"non-finite value (NaN or infinity) in frame {bad}")
    _check_magnitudes(motion, names, channels)
    return Bvh(
        list(names),
        list(parents),
        np.array(offsets, dtype=np.float64).reshape(-1, 3),
        [list(c) for c in channels],
        list(is_end),
        frame_time,
        motion,
    )


def _check_magnitudes(motion: np.ndarray, names, channels) -> None:
    """Refuse a rotation beyond limits.MAX_ROTATION_DEG or a position beyond limits.MAX_FILE_UNITS:
    corrupt numbers, which would otherwise be read as motion (a 1e308-degree rotation is a
    one-frame glitch) or overflow the kinematics."""
    kinds = [c for ch in channels for c in ch]
    bound = np.array([limits.MAX_ROTATION_DEG if c in ROTATION_CHANNELS else limits.MAX_FILE_UNITS for c in kinds])
    at = limits.first_over(motion, bound)
    if at is None:
        return
    frame, col = at
    joint = next(names[i] for i, k in enumerate(np.cumsum([len(ch) for ch in channels])) if col < k)
    channel = kinds[col].capitalize()
    if kinds[col] in ROTATION_CHANNELS:
        what = f"degrees (beyond {limits.MAX_ROTATION_DEG:,.0f})"
    else:
        what = f"file units (beyond {limits.MAX_FILE_UNITS:,.0f}: 10 km even in millimetres)"
    raise BvhFormatError(f"frame {frame}: {joint} {channel} is {motion[frame, col]:g} {what}: corrupt data")


@functools.lru_cache(maxsize=64)
def _hierarchy(head: str):
    """_parse_hierarchy once per distinct header: a corpus shares one rig, and the token loop
    cost 0.2 ms of a 100-frame take's 5 ms (measured).  Frozen, so no caller edits the cache."""
    names, parents, offsets, channels, is_end = _parse_hierarchy(head)
    return tuple(names), tuple(parents), tuple(map(tuple, offsets)), tuple(map(tuple, channels)), tuple(is_end)


MOTION_CHUNK_CHARS = 1 << 22  # the motion block is parsed in pieces of about 4 MB of text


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
        out[filled : filled + n] = vals[:n]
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
    """Every number of some whole lines, in order.  Arrow's whitespace split and string->double
    cast first: 3.6x numpy's loadtxt on the shared BVH files and corpora (1.15 against 4.15 s for
    191 MB of motion text, measured), with the same doubles (both round correctly; the
    test compares every value's bits).  What Arrow refuses (a stray word, non-ASCII spacing)
    goes to numpy, whose answer or error stands: numpy's C line parser (loadtxt), then, for
    frames wrapped over lines, fromstring's one pass over any whitespace."""
    text = chunk.strip()  # the split keeps an empty token at either end
    if not text:
        return np.zeros(0)  # (fromstring reads blank text as [-1.0])
    values = _arrow_values(text)
    if values is not None:
        return values
    try:
        return np.loadtxt(chunk.splitlines(), dtype=np.float64, comments=None, ndmin=2).ravel()
    except ValueError:
        pass
    try:  # numpy >= 2 refuses trailing non-numbers
        return np.fromstring(chunk, sep=" ")
    except ValueError:
        bad = next((t for t in chunk.split() if not _is_number(t)), "?")
        raise BvhFormatError(f"non-numeric value {bad[:20]!r} in the motion data") from None


def _arrow_values(text: str) -> np.ndarray | None:
    """The whitespace-separated numbers of `text` (no blank ends), or None where Arrow cannot
    read one of them.  Imported here: only reading a motion block needs Arrow's kernels."""
    import pyarrow as pa
    import pyarrow.compute as pc

    try:
        tokens = pc.list_flatten(pc.ascii_split_whitespace(pa.array([text], type=pa.large_string())))
        return pc.cast(tokens, pa.float64()).to_numpy()
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, UnicodeEncodeError):  # (a lone surrogate)
        return None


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
            return [float(x) for x in toks[k : k + count]], k + count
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
                if u == "ROOT" and stack:  # would silently cut the enclosing joint's subtree off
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
            if limits.first_over(np.array(vals), limits.MAX_FILE_UNITS) is not None:
                raise BvhFormatError(
                    f"OFFSET of {names[stack[-1]]} is beyond {limits.MAX_FILE_UNITS:,.0f} file units: corrupt data"
                )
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
            chs = [c.lower() for c in toks[i + 2 : i + 2 + count]]
            if len(chs) != count or any(c not in ROTATION_CHANNELS and c not in POSITION_CHANNELS for c in chs):
                raise BvhFormatError(
                    f"bad channel list for {names[stack[-1]]}: {' '.join(toks[i + 2 : i + 2 + count])}"
                )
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


_MOTION_HEADER = re.compile(
    r"\s*Frames\s*:?\s*(\S+)\s*\n?\s*Frame\s+Time\s*:?\s*(\S+)[ \t]*(?:\r?\n|$)", flags=re.IGNORECASE
)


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
    why = limits.frame_time_problem(frame_time)
    if why:
        raise BvhFormatError(why)
    return frames, frame_time, m.end()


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
    """Write atomically (temporary name, fsync, rename)."""
    atomic_write_text(Path(path), format_bvh(bvh))
