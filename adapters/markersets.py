"""What the mocap adapters share: Plug-in Gait joint centres, units, the up axis, CSV numbers.

Plug-in Gait (Vicon's full-body marker set, after Davis et al. 1991, the "Newington" gait model)
puts markers on the skin; the joint centres the retargeting stage wants are estimated from them
with one small, cited rule per joint (see `plugin_gait_points`).  `plugin_gait_markers` is the
inverse used by the sample corpus: it places virtual markers on the canonical body at the offsets
those rules assume, so a synthetic file recovers its joints.

Subject measurements the rules need (knee, ankle and elbow widths, marker diameter) come from the
file when it has them (C3D PROCESSING parameters, as Nexus writes them) and are otherwise
estimated from segment lengths with adult proportions (`DEFAULT_WIDTH_RATIOS`).
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.adapters.base import AdapterError
from animgan.core import skeleton as sk

UNITS = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}
UNIT_WORDS = {
    "meters": "m",
    "metres": "m",
    "meter": "m",
    "m": "m",
    "centimeters": "cm",
    "centimetres": "cm",
    "cm": "cm",
    "millimeters": "mm",
    "millimetres": "mm",
    "mm": "mm",
    "inches": "in",
    "in": "in",
    "feet": "ft",
    "ft": "ft",
    "dm": "dm",
}
MAX_VALUES = 400_000_000  # frames x columns, checked before parsing the numbers
MAX_COORD_M = 1.0e4  # a body point 10 km from the origin is corrupt data
# Cheap bounds checked before a line is split into cells or parsed: a data cell is a number or
# empty ("-1234.5678901234567" is 18 characters; 64 is generous), so a line of more than 64
# characters per header column is no data row; a header row past 1 MiB (~40,000 columns of
# 25-character names; Motive's full-body skeleton export has 767) is refused unsplit.
MAX_CELL_CHARS = 64
MAX_HEADER_LINE_CHARS = 1 << 20
CHUNK_CHARS = 1 << 22  # data text is filled and parsed about 4 MB at a time
_NON_SPACE = re.compile(r"\S")


# ------------------------------------------------------------------------------ small helpers
def csv_cells(line: str, path=None) -> list[str]:
    """One CSV line's cells.  The csv module refuses a stray carriage return or NUL inside a line
    with csv.Error: an AdapterError when `path` is given, no cells (not this format) otherwise."""
    try:
        return next(csv.reader([line]), [])
    except csv.Error as e:
        if path is None:
            return []
        raise AdapterError(path, f"CSV: unreadable line {line[:40]!r} ({e})") from None


def unit_scale(path, word: str | None) -> float:
    """Metres per file unit for a units word ("mm", "Millimeters", ...)."""
    key = (word or "").strip().lower()
    if key not in UNIT_WORDS:
        raise AdapterError(path, f"unknown length unit {word!r} (known: {', '.join(sorted(UNITS))})")
    return UNITS[UNIT_WORDS[key]]


TYPICAL_LEG_M = 0.86  # hip-to-ankle of an adult (0.49 H at H = 1.75 m)


def detect_unit(leg_file_units: float) -> str:
    """The unit in which a leg of this many file units is an adult's leg."""
    return min(UNITS, key=lambda u: abs(np.log(leg_file_units * UNITS[u] / TYPICAL_LEG_M)))


def up_rotation(up: str) -> np.ndarray:
    """Proper rotation taking the named up axis ("y", "z", "-y", "x", ...) to +Y."""
    key = up.strip().lower()
    axes = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    sign = -1.0 if key.startswith("-") else 1.0
    key = key.lstrip("+-")
    if key not in axes:
        raise ValueError(f"up axis {up!r} is not one of x, y, z (optionally signed)")
    v = sign * np.array(axes[key], dtype=float)
    if key == "y":
        return np.eye(3) if sign > 0 else np.diag([1.0, -1.0, -1.0])
    if key == "z" and sign > 0:
        return Rotation.from_euler("x", -90, degrees=True).as_matrix()  # (x, y, z) -> (x, z, -y)
    r, _ = Rotation.align_vectors([[0.0, 1.0, 0.0]], [v])
    return r.as_matrix()


def detect_up(points: dict[str, np.ndarray]) -> str:
    """The file's up axis from head-above-feet, averaged over the frames that have both."""
    feet = 0.5 * (points["LeftFoot"] + points["RightFoot"])
    v = np.nanmean(points["Head"] - feet, axis=0)
    if not np.isfinite(v).all():
        raise ValueError("no frame has both the head and the feet")
    axis = int(np.argmax(np.abs(v)))
    return ("-" if v[axis] < 0 else "") + "xyz"[axis]


def to_canonical_frame(points: dict[str, np.ndarray], scale: float, up: str) -> dict[str, np.ndarray]:
    """File units and axes -> metres, Y up."""
    R = up_rotation(up) * scale
    return {k: v @ R.T for k, v in points.items()}


def head_lines(path, text: str, start: int = 0) -> Iterator[tuple[str, int]]:
    """The lines of text[start:], lazily, as (line without its newline, index of that newline or
    len(text)); a line over MAX_HEADER_LINE_CHARS is refused before it is copied or split, so
    only the lines a header parser reads are checked (slicing the text by lines copied all of it)."""
    pos = start
    while pos < len(text):
        nl = text.find("\n", pos, pos + MAX_HEADER_LINE_CHARS + 1)
        if nl < 0:
            if len(text) - pos > MAX_HEADER_LINE_CHARS:
                line = text.count("\n", 0, pos) + 1
                raise AdapterError(
                    path, f"header line {line} is over {MAX_HEADER_LINE_CHARS} characters (not a header row)"
                )
            nl = len(text)
        yield text[pos:nl], nl
        pos = nl + 1


def check_data_lines(path, text: str, start: int, end: int, n_cols: int, first_line: int) -> None:
    """Refuse, before any line of text[start:end] is split or parsed, a data line that cannot hold
    `n_cols` cells: longer than MAX_CELL_CHARS a column, or with more cells than columns.

    Line boundaries are found by window: rfind the last newline within the longest allowed line,
    so the loop steps a line's worth at a time, and a 200 MB line costs one failed search.  Cells
    are counted per ~4 MB chunk with str.count (a line is looked at only when a chunk has too many)."""
    limit = n_cols * MAX_CELL_CHARS + 1  # + 1: a CR before the newline
    pos = chunk = start
    while pos < end:
        if end - pos <= limit:
            pos = end
        else:
            nl = text.rfind("\n", pos, pos + limit + 1)
            if nl < 0:
                _too_long(path, text, start, pos, end, n_cols, first_line)
            pos = nl + 1
        if pos - chunk >= CHUNK_CHARS or pos >= end:
            _check_cells(path, text, start, chunk, pos, n_cols, first_line)
            chunk = pos


def _too_long(path, text: str, start: int, pos: int, end: int, n_cols: int, first_line: int):
    stop = text.find("\n", pos, end)
    size = (end if stop < 0 else stop) - pos
    line = first_line + text.count("\n", start, pos)
    raise AdapterError(
        path,
        f"data line {line} is {size} characters: too long for the {n_cols} columns "
        f"the header names (at most {MAX_CELL_CHARS} characters a cell)",
    )


def _check_cells(path, text: str, start: int, a: int, b: int, n_cols: int, first_line: int) -> None:
    """More commas in text[a:b] than its lines may hold (n_cols - 1 each): name the first such line."""
    lines = text.count("\n", a, b) + (text[b - 1] != "\n")
    if text.count(",", a, b) <= lines * (n_cols - 1):
        return
    for k, ln in enumerate(text[a:b].split("\n")):
        if ln.count(",") >= n_cols:
            line = first_line + text.count("\n", start, a) + k
            raise AdapterError(
                path, f"data line {line} has {ln.count(',') + 1} cells: more than the {n_cols} columns the header names"
            )


def numeric_block(
    path, text: str, first_line: int, n_cols: int | None = None, start: int = 0, end: int | None = None
) -> np.ndarray:
    """Comma-separated numbers text[start:end] -> (rows, cols) float array; empty cells -> NaN.

    Uses numpy's C parser (np.loadtxt) after writing "nan" into empty cells, so a ragged row or a
    non-numeric cell is an error naming the file line.  `first_line` is the 1-based file line of
    the block's first row.  The text is filled and handed to loadtxt a chunk of lines at a time
    (one loadtxt call, so its checks span every row): filling the whole block and wrapping it
    in StringIO held ~6 copies of the text (StringIO keeps 4 bytes a character)."""
    end = len(text) if end is None else end
    while end > start and text[end - 1] in "\r\n":
        end -= 1
    if _NON_SPACE.search(text, start, end) is None:
        raise AdapterError(path, "no data rows")
    n_rows = text.count("\n", start, end) + 1
    if n_cols is None:
        nl = text.find("\n", start, end)
        n_cols = text.count(",", start, end if nl < 0 else nl) + 1
        check_cols = False
    else:
        check_cols = True
    if n_rows * max(n_cols, 1) > MAX_VALUES:
        raise AdapterError(path, f"{n_rows} rows x {n_cols} columns exceeds the {MAX_VALUES}-value limit")
    try:
        data = np.loadtxt(_filled_lines(text, start, end), delimiter=",", dtype=np.float64, ndmin=2, comments=None)
    except ValueError as e:
        raise AdapterError(path, _loadtxt_reason(str(e), first_line)) from None
    if check_cols and data.shape[1] != n_cols:
        raise AdapterError(path, f"data rows have {data.shape[1]} columns, the header names {n_cols}")
    if np.isinf(data).any():
        r, c = np.argwhere(np.isinf(data))[0]
        raise AdapterError(path, f"infinite value at file line {first_line + int(r)}, column {int(c) + 1}")
    return data


def _filled_lines(text: str, start: int, end: int) -> Iterator[str]:
    """The lines of text[start:end] with empty cells filled, a chunk of whole lines at a time
    (_fill_empty's rules are local to a line, so chunks fill as the whole block does)."""
    a = start
    while a < end:
        nl = text.find("\n", min(a + CHUNK_CHARS, end), end)
        b = end if nl < 0 else nl + 1
        lines = _fill_empty(text[a:b]).split("\n")
        if b < end:
            lines.pop()  # the empty piece after the chunk's last newline
        yield from lines
        a = b


def _fill_empty(text: str) -> str:
    """Write "nan" into empty cells (line start, between commas, line end).  Plain str.replace:
    a regex here costs more than the number parsing; two passes cover runs of empty cells."""
    t = text.replace(",,", ",nan,").replace(",,", ",nan,")
    t = t.replace("\n,", "\nnan,").replace(",\r\n", ",nan\r\n").replace(",\n", ",nan\n")
    if t.startswith(","):
        t = "nan" + t
    if t.endswith(","):
        t += "nan"
    return t


def _loadtxt_reason(msg: str, first_line: int) -> str:
    """numpy's parse error -> a reason with the file line (numpy counts rows from 1 for ragged
    rows and from 0 for bad values)."""
    m = re.search(r"number of columns changed from (\d+) to (\d+) at row (\d+)", msg)
    if m:
        return (
            f"ragged row: file line {first_line + int(m.group(3)) - 1} has {m.group(2)} cells, "
            f"the rows before it {m.group(1)}"
        )
    m = re.search(r"could not convert string '(.*)' to float64 at row (\d+), column (\d+)", msg)
    if m:
        return f"non-numeric cell {m.group(1)[:40]!r} at file line {first_line + int(m.group(2))}, column {m.group(3)}"
    return f"bad data block: {msg[:200]}"


def check_points(path, points: dict[str, np.ndarray]) -> None:
    """Refuse absurd coordinates (corrupt numbers) and tracks with no observed frame."""
    for name, v in points.items():
        if np.nanmax(np.abs(v), initial=0.0) > MAX_COORD_M:
            raise AdapterError(path, f"{name} lies over {MAX_COORD_M:g} m from the origin (corrupt data or wrong unit)")
    req = ("Hips", "Head", "LeftFoot", "RightFoot")
    if not any(np.isfinite(points[n]).all(axis=1).any() for n in req if n in points):
        raise AdapterError(path, "no frame observes the body (all coordinates missing)")


def frame_times(path, n: int, fps: float | None, time_col: np.ndarray | None) -> tuple[np.ndarray, float]:
    """Frame times from a time column when it is usable, else from the rate."""
    if (
        time_col is not None
        and len(time_col) == n
        and np.isfinite(time_col).all()
        and (n == 1 or np.all(np.diff(time_col) > 0))
    ):
        t = np.asarray(time_col, dtype=np.float64)
        rate = fps if fps else (float((n - 1) / (t[-1] - t[0])) if n > 1 else 0.0)
        if rate and np.isfinite(rate) and rate > 0:
            return t - t[0], float(rate)
    if not fps or not np.isfinite(fps) or fps <= 0 or fps > 10000:
        raise AdapterError(path, f"no usable frame rate ({fps!r}) and no usable time column")
    return np.arange(n) / float(fps), float(fps)


# ------------------------------------------------------------------------------- Plug-in Gait
HEAD = ("LFHD", "RFHD", "LBHD", "RBHD")
TORSO = ("C7", "T10", "CLAV", "STRN")
ARM = ("SHO", "ELB", "WRA", "WRB")
LEG = ("THI", "KNE", "TIB", "ANK")
PELVIS = ("LASI", "RASI")
REQUIRED_MARKERS = HEAD + TORSO + PELVIS + tuple(s + m for s in "LR" for m in ARM + LEG)
OPTIONAL_MARKERS = (
    "LPSI",
    "RPSI",
    "SACR",
    "RBAK",
    "LFIN",
    "RFIN",
    "LTOE",
    "RTOE",
    "LHEE",
    "RHEE",
    "LUPA",
    "RUPA",
    "LFRM",
    "RFRM",
)

MARKER_DIAMETER_M = 0.014  # Plug-in Gait's default marker diameter
# Segment width as a fraction of the segment length, for when the file has no measurement:
# knee ~0.24 x thigh, ankle (malleoli) ~0.16 x shank, elbow ~0.22 x upper arm (adult averages,
# about 103, 69 and 72 mm for a 1.75 m adult).
DEFAULT_WIDTH_RATIOS = {"Knee": 0.24, "Ankle": 0.16, "Elbow": 0.22}
PELVIC_DEPTH_M = 0.150  # the sample corpus's ASIS-to-PSIS distance
HEAD_DROP = 0.55  # head joint below the head-marker centre, x front-back spacing
SHOULDER_DROP = 0.17  # shoulder centre below SHO, x bi-acromial distance


@dataclass
class Measurements:
    """Subject measurements in metres (None: estimate)."""

    knee_width: dict[str, float | None]
    ankle_width: dict[str, float | None]
    elbow_width: dict[str, float | None]
    marker_diameter: float = MARKER_DIAMETER_M

    @classmethod
    def unknown(cls) -> "Measurements":
        none = {"L": None, "R": None}
        return cls(dict(none), dict(none), dict(none))


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, np.nan)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1, keepdims=True)


def _perp(v: np.ndarray, axis_unit: np.ndarray) -> np.ndarray:
    return v - _dot(v, axis_unit) * axis_unit


def subjects(labels: list[str]) -> dict[str, dict[str, int]]:
    """Group "Subject:MARKER" labels by subject: prefix -> {MARKER (upper case): column}."""
    out: dict[str, dict[str, int]] = {}
    for i, lab in enumerate(labels):
        prefix, _, name = lab.strip().rpartition(":")
        out.setdefault(prefix, {}).setdefault(name.strip().upper(), i)
    return out


def missing_markers(names: set[str]) -> list[str]:
    miss = [m for m in REQUIRED_MARKERS if m not in names]
    if not ({"LPSI", "RPSI"} <= names or "SACR" in names):
        miss.append("LPSI+RPSI or SACR")
    return miss


def chord(proximal: np.ndarray, plane_point: np.ndarray, marker: np.ndarray, d: float) -> np.ndarray:
    """Plug-in Gait's chord function (Davis et al. 1991; Vicon Plug-in Gait reference guide).

    The joint centre J lies in the plane of `proximal` (the joint centre above), `plane_point`
    (the segment's wand marker) and `marker` (on the joint's flexion axis), at distance d from the
    marker, with J->proximal perpendicular to J->marker (J sits on the circle whose diameter is
    marker-proximal), on the side away from the wand (the wand is lateral, J medial)."""
    u = _unit(proximal - marker)
    D = np.linalg.norm(proximal - marker, axis=-1, keepdims=True)
    w = -_unit(_perp(plane_point - marker, u))
    cos_a = np.clip(d / np.where(D > 1e-9, D, np.nan), -1.0, 1.0)
    return marker + d * (cos_a * u + np.sqrt(1.0 - cos_a**2) * w)


def hinge_centre(proximal: np.ndarray, distal: np.ndarray, marker: np.ndarray, d: float, left: bool) -> np.ndarray:
    """A hinge's centre J from the epicondyle marker M on its axis: |J - M| = d and the axis
    J->M perpendicular to both segments (J->proximal and J->distal), the two conditions Plug-in
    Gait's chord function imposes on one segment, applied to both.  Of the two mirror solutions
    the one with the lateral epicondyle (left arm: axis . (upper x fore) < 0) is kept."""
    s = proximal - marker
    w = distal - marker
    ss, ww, sw = _dot(s, s), _dot(w, w), _dot(s, w)
    det = ss * ww - sw**2
    det = np.where(np.abs(det) > 1e-18, det, np.nan)
    # a = alpha s + beta w + gamma n with a.s = a.w = -d
    alpha = -d * (ww - sw) / det
    beta = -d * (ss - sw) / det
    a0 = alpha * s + beta * w
    n = _unit(np.cross(s, w))
    gamma = np.sqrt(np.clip(1.0 - _dot(a0, a0), 0.0, None)) * (1.0 if left else -1.0)
    a = _unit(a0 + gamma * n)
    return marker - d * a


def harrington_hips(lasi: np.ndarray, rasi: np.ndarray, psis_mid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hip joint centres (left, right) by Harrington et al. 2007 (J Biomech 40:595-602), the
    equations from pelvic width PW (inter-ASIS) and depth PD (ASIS-mid to PSIS-mid), in mm in
    the ISB pelvis frame (origin ASIS midpoint; x anterior, y superior, z right):
        x = -0.24 PD - 9.9,  y = -0.30 PW - 10.9,  z = +-(0.33 PW + 7.3)."""
    origin = 0.5 * (lasi + rasi)
    z = _unit(rasi - lasi)
    x = _unit(_perp(origin - psis_mid, z))
    y = np.cross(z, x)
    pw = np.linalg.norm(rasi - lasi, axis=-1, keepdims=True) * 1000.0
    pd = np.linalg.norm(origin - psis_mid, axis=-1, keepdims=True) * 1000.0
    base = origin + (x * (-0.24 * pd - 9.9) + y * (-0.30 * pw - 10.9)) / 1000.0
    lat = z * (0.33 * pw + 7.3) / 1000.0
    return base - lat, base + lat


def _median_len(a: np.ndarray, b: np.ndarray) -> float:
    v = np.linalg.norm(a - b, axis=-1)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def plugin_gait_points(m: dict[str, np.ndarray], meas: Measurements | None = None) -> dict[str, np.ndarray]:
    """Plug-in Gait markers (metres, any axes) -> canonical body points (same axes).

    Per joint:
    * hips (LeftUpLeg/RightUpLeg): Harrington et al. 2007 regression (`harrington_hips`); the
      pelvis (Hips) is their midpoint, as the canonical root is.
    * knee (LeftLeg): chord function of hip centre, THI and KNE with offset knee width / 2 +
      marker radius (Davis et al. 1991; Vicon Plug-in Gait).
    * ankle (LeftFoot): chord function of knee centre, TIB and ANK, offset ankle width / 2 +
      marker radius (same sources).
    * ball of the foot (LeftToeBase): the TOE marker (Plug-in Gait's foot ends at TOE).
    * shoulder (LeftArm): SHO moved down the thorax axis by 17 % of the bi-acromial distance,
      the value quoted for the upper-extremity model of Rab, Petuskey & Bagley 2002 (Gait Posture
      15:113-119; the fraction is UNVERIFIED against the paper); thorax axis from the midpoint of
      T10/STRN to that of C7/CLAV (Plug-in Gait's thorax).
    * elbow (LeftForeArm): `hinge_centre` from ELB, shoulder and wrist centres, offset elbow width
      / 2 + marker radius.
    * wrist (LeftHand): midpoint of WRA and WRB (Plug-in Gait's wrist bar, without its
      wrist-thickness offset); hand end = FIN; hand roll from the bar (WRA radial).
    * neck: midpoint of C7 and CLAV; chest: midpoint of T10 and STRN.
    * head: centre of the four head markers, lowered along the head's up axis by HEAD_DROP x
      the front-back marker spacing (head markers ring the skull above the top of the neck);
      head top and face direction from the same markers.
    """
    meas = meas or Measurements.unknown()
    r = meas.marker_diameter / 2
    p: dict[str, np.ndarray] = {}
    psis = 0.5 * (m["LPSI"] + m["RPSI"]) if "LPSI" in m and "RPSI" in m else m["SACR"]
    lh, rh = harrington_hips(m["LASI"], m["RASI"], psis)
    p["LeftUpLeg"], p["RightUpLeg"] = lh, rh
    p["Hips"] = 0.5 * (lh + rh)
    p["Neck"] = 0.5 * (m["C7"] + m["CLAV"])
    p["Chest"] = 0.5 * (m["T10"] + m["STRN"])
    up_thorax = _unit(p["Neck"] - p["Chest"])
    biacromial = np.linalg.norm(m["LSHO"] - m["RSHO"], axis=-1, keepdims=True)
    front = 0.5 * (m["LFHD"] + m["RFHD"])
    back = 0.5 * (m["LBHD"] + m["RBHD"])
    centre = 0.5 * (front + back)
    fwd = front - back
    lat = 0.5 * (m["LFHD"] + m["LBHD"]) - 0.5 * (m["RFHD"] + m["RBHD"])
    up_head = _unit(np.cross(fwd, lat))
    spacing = np.linalg.norm(fwd, axis=-1, keepdims=True)
    p["Head"] = centre - HEAD_DROP * spacing * up_head
    p["HeadTop"] = centre + 0.1 * up_head
    p["HeadFront"] = centre + 0.1 * _unit(fwd)
    for s, side, sgn in (("L", "Left", 1.0), ("R", "Right", -1.0)):
        hip = p[side + "UpLeg"]
        kw = meas.knee_width.get(s) or DEFAULT_WIDTH_RATIOS["Knee"] * _median_len(hip, m[s + "KNE"])
        knee = chord(hip, m[s + "THI"], m[s + "KNE"], kw / 2 + r)
        aw = meas.ankle_width.get(s) or DEFAULT_WIDTH_RATIOS["Ankle"] * _median_len(knee, m[s + "ANK"])
        ankle = chord(knee, m[s + "TIB"], m[s + "ANK"], aw / 2 + r)
        p[side + "Leg"], p[side + "Foot"] = knee, ankle
        if s + "TOE" in m:
            p[side + "ToeBase"] = m[s + "TOE"]
        sjc = m[s + "SHO"] - SHOULDER_DROP * biacromial * up_thorax
        wjc = 0.5 * (m[s + "WRA"] + m[s + "WRB"])
        ew = meas.elbow_width.get(s) or DEFAULT_WIDTH_RATIOS["Elbow"] * _median_len(sjc, m[s + "ELB"])
        p[side + "Arm"] = sjc
        p[side + "ForeArm"] = hinge_centre(sjc, wjc, m[s + "ELB"], ew / 2 + r, left=(s == "L"))
        p[side + "Hand"] = wjc
        if s + "FIN" in m:
            p[side + "HandEnd"] = m[s + "FIN"]
            radial = m[s + "WRA"] - m[s + "WRB"]
            p[side + "HandUp"] = wjc + 0.1 * _unit(sgn * np.cross(radial, m[s + "FIN"] - wjc))
    return p


def plugin_gait_markers(points: dict[str, np.ndarray], g: np.ndarray, meas: Measurements) -> dict[str, np.ndarray]:
    """Virtual Plug-in Gait markers on the canonical body (the sample corpus's source).

    `points`: canonical joint positions by name (metres, Y up); `g`: world rotations (T, 21, 3, 3)
    of the canonical joints, whose rest frames are the world axes (X left, Y up, Z forward).
    Markers sit where `plugin_gait_points`'s rules expect them, so those rules give the joints
    back (up to the sample's small non-hinge jitter at near-straight elbows)."""
    idx = sk.INDEX

    def axis(joint: str, local) -> np.ndarray:
        return g[:, idx[joint]] @ np.asarray(local, dtype=float)

    def known_width(widths: dict[str, float | None], side: str, what: str) -> float:
        w = widths[side]
        if w is None:  # the virtual markers need the subject's widths (sample_measurements)
            raise ValueError(f"plugin_gait_markers needs every width: the {side} {what} width is None")
        return w

    r = meas.marker_diameter / 2
    m: dict[str, np.ndarray] = {}
    # pelvis: invert Harrington for the canonical hip width
    hw_mm = 1000.0 * float(np.linalg.norm(sk.OFFSETS[idx["LeftUpLeg"]]))
    pw, pd = (hw_mm - 7.3) / 0.33, 1000.0 * PELVIC_DEPTH_M
    fwd, up, left = axis("Hips", (0, 0, 1)), axis("Hips", (0, 1, 0)), axis("Hips", (1, 0, 0))
    mid = 0.5 * (points["LeftUpLeg"] + points["RightUpLeg"])
    origin = mid + (fwd * (0.24 * pd + 9.9) + up * (0.30 * pw + 10.9)) / 1000.0
    m["LASI"], m["RASI"] = origin + left * pw / 2000.0, origin - left * pw / 2000.0
    psis = origin - fwd * pd / 1000.0
    m["LPSI"], m["RPSI"] = psis + 0.045 * left, psis - 0.045 * left
    # thorax
    cf, cu, cl = axis("Chest", (0, 0, 1)), axis("Chest", (0, 1, 0)), axis("Chest", (1, 0, 0))
    m["C7"] = points["Neck"] - 0.07 * cf + 0.015 * cu
    m["CLAV"] = points["Neck"] + 0.07 * cf - 0.015 * cu
    m["T10"] = points["Chest"] - 0.10 * cf
    m["STRN"] = points["Chest"] + 0.10 * cf
    m["RBAK"] = points["Chest"] - 0.09 * cf - 0.07 * cl + 0.08 * cu
    up_thorax = _unit(points["Neck"] - points["Chest"])
    biacromial = np.linalg.norm(points["LeftArm"] - points["RightArm"], axis=-1, keepdims=True)
    # head: a ring of four markers above the top of the neck
    spacing, width = 0.19, 0.15
    hf, hu, hl = axis("Head", (0, 0, 1)), axis("Head", (0, 1, 0)), axis("Head", (1, 0, 0))
    centre = points["Head"] + HEAD_DROP * spacing * hu
    for name, sf, sl in (("LFHD", 1, 1), ("RFHD", 1, -1), ("LBHD", -1, 1), ("RBHD", -1, -1)):
        m[name] = centre + sf * spacing / 2 * hf + sl * width / 2 * hl
    for s, side, sgn in (("L", "Left", 1.0), ("R", "Right", -1.0)):
        # leg: KNE/ANK on the lateral flexion axis, wands lateral in the hip-knee-KNE plane
        thigh = _unit(points[side + "Leg"] - points[side + "UpLeg"])
        lat_t = _unit(_perp(sgn * axis(side + "UpLeg", (1, 0, 0)), thigh))
        dk = known_width(meas.knee_width, s, "knee") / 2 + r
        m[s + "KNE"] = points[side + "Leg"] + dk * lat_t
        m[s + "THI"] = 0.5 * (points[side + "UpLeg"] + points[side + "Leg"]) + (dk + 0.03) * lat_t
        shank = _unit(points[side + "Foot"] - points[side + "Leg"])
        lat_s = _unit(_perp(sgn * axis(side + "Leg", (1, 0, 0)), shank))
        da = known_width(meas.ankle_width, s, "ankle") / 2 + r
        m[s + "ANK"] = points[side + "Foot"] + da * lat_s
        m[s + "TIB"] = 0.5 * (points[side + "Leg"] + points[side + "Foot"]) + (da + 0.03) * lat_s
        m[s + "TOE"] = points[side + "ToeBase"]
        m[s + "HEE"] = points[side + "Foot"] + axis(side + "Foot", (0, -0.06, -0.06))
        # arm: SHO above the shoulder centre, ELB on the lateral epicondyle, wrist bar, FIN
        m[s + "SHO"] = points[side + "Arm"] + SHOULDER_DROP * biacromial * up_thorax
        upper = _unit(points[side + "ForeArm"] - points[side + "Arm"])
        fore = _unit(points[side + "Hand"] - points[side + "ForeArm"])
        # ELB on the flexion axis: the bend plane's normal (lateral side) once the elbow bends
        # clearly; for a near-straight arm the humerus' rest +Y (the lateral epicondyle).
        bend = np.cross(upper, fore)
        sin_b = np.linalg.norm(bend, axis=-1, keepdims=True)
        w = np.clip((np.degrees(np.arcsin(np.clip(sin_b, 0, 1))) - 4.0) / 4.0, 0.0, 1.0)
        hum = _unit(_perp(axis(side + "Arm", (0, 1, 0)), upper))
        lat_e = _unit(_perp(w * (-sgn) * np.nan_to_num(_unit(bend)) + (1 - w) * hum, upper))
        de = known_width(meas.elbow_width, s, "elbow") / 2 + r
        m[s + "ELB"] = points[side + "ForeArm"] + de * lat_e
        m[s + "UPA"] = 0.5 * (points[side + "Arm"] + points[side + "ForeArm"]) + 0.05 * lat_e
        m[s + "FRM"] = 0.5 * (points[side + "ForeArm"] + points[side + "Hand"]) + axis(side + "ForeArm", (0, 0.04, 0))
        radial = axis(side + "Hand", (0, 0, 1))  # thumb forward, palms down
        m[s + "WRA"] = points[side + "Hand"] + 0.03 * radial
        m[s + "WRB"] = points[side + "Hand"] - 0.03 * radial
        m[s + "FIN"] = points[side + "Hand"] + axis(side + "Hand", (sgn * 0.08, 0, 0))
    return m


def sample_measurements() -> Measurements:
    """The widths the sample corpus's virtual subject has (the default ratios x canonical lengths)."""
    L = np.linalg.norm(sk.OFFSETS, axis=1)
    idx = sk.INDEX
    k = DEFAULT_WIDTH_RATIOS["Knee"] * L[idx["LeftLeg"]]
    a = DEFAULT_WIDTH_RATIOS["Ankle"] * L[idx["LeftFoot"]]
    e = DEFAULT_WIDTH_RATIOS["Elbow"] * L[idx["LeftForeArm"]]
    return Measurements({"L": k, "R": k}, {"L": a, "R": a}, {"L": e, "R": e})


def pig_takes_points(
    path, labels: list[str], xyz: np.ndarray, scale: float, meas: Measurements | None = None
) -> list[tuple[str, dict[str, np.ndarray]]]:
    """Marker columns (T, n, 3 in file units) -> [(subject, body points in metres, file axes)].

    Each subject with a full-body Plug-in Gait set gives one track; a file with none is refused,
    naming what the closest subject lacks."""
    groups = subjects(labels)
    found, best = [], None
    for subj, cols in groups.items():
        miss = missing_markers(set(cols))
        if miss:
            if best is None or len(miss) < len(best[1]):
                best = (subj, miss)
            continue
        markers = {name: xyz[:, c] * scale for name, c in cols.items() if name in REQUIRED_MARKERS + OPTIONAL_MARKERS}
        found.append((subj, plugin_gait_points(markers, meas)))
    if not found:
        subj, miss = best if best else ("", list(REQUIRED_MARKERS))
        have = sorted(groups.get(subj, {}))
        raise AdapterError(
            path,
            f"markers are not a full-body Plug-in Gait set, so no joint centres can be "
            f"estimated: subject {subj or '(unnamed)'} lacks {describe_missing(miss)} "
            f"(it has {len(have)} markers: {', '.join(have[:10])}{', ...' if len(have) > 10 else ''})",
        )
    return found


REGIONS = {
    "head": HEAD,
    "thorax": TORSO,
    "pelvis": PELVIS + ("LPSI+RPSI or SACR",),
    "left arm": tuple("L" + m for m in ARM),
    "right arm": tuple("R" + m for m in ARM),
    "left leg": tuple("L" + m for m in LEG),
    "right leg": tuple("R" + m for m in LEG),
}


def describe_missing(miss: list[str]) -> str:
    """Missing markers grouped by body region: "head (all: LFHD ...), left leg (LKNE)"."""
    parts = []
    for region, names in REGIONS.items():
        gone = [n for n in names if n in miss]
        if gone:
            parts.append(f"{region} ({'all: ' if len(gone) == len(names) else ''}{' '.join(gone)})")
    return ", ".join(parts)


def orient(path, pts: dict[str, np.ndarray], up: str | None, default: str) -> tuple[dict[str, np.ndarray], str]:
    """Metres in file axes -> Y up: the given axis, else the detected one, else `default`."""
    axis = up
    if axis is None:
        try:
            axis = detect_up(pts)
        except ValueError:
            axis = default
    try:
        return to_canonical_frame(pts, 1.0, axis), axis
    except ValueError as e:
        raise AdapterError(path, str(e)) from None


def safe_sidecar(folder: Path, rel: str, path) -> Path:
    """A path named inside a sidecar, resolved; it must stay inside the data file's folder."""
    base = Path(folder).resolve()
    target = (base / rel).resolve()
    if not target.is_relative_to(base):
        raise AdapterError(path, f"mapping names {rel!r}, which resolves outside the file's folder")
    return target
