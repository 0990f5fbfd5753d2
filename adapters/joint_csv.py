"""Generic joint-position CSV: one row per frame, three columns per joint, plus a small mapping.

    # animgan joint-csv                      <- optional marker line (comments may follow)
    frame,time,pelvis_x,pelvis_y,pelvis_z,l_hip_x,...

Coordinate columns may be spelled `<joint>_x`, `<joint>_X`, `<joint>.x`, `<joint>.X` or
`<joint> x`; a `time` column (seconds) or a `frame` column (then the rate comes from the mapping
or the `fps=` option) orders the rows.  Empty cells are gaps.

The mapping is JSON, `<file>.mapping.json` beside the file or `joints.json` in its folder:

    {"units": "mm", "up": "z", "fps": 60, "joints": {"Hips": "pelvis", "LeftUpLeg": "l_hip", ...}}

`joints` maps canonical body points (animgan.ops.retarget.BODY_POINTS) to the file's joint
names, or names a JSON file holding that object (resolved inside the data file's folder, never
outside it).  Without `joints`, the build's `joint_map=` file (same shape) is used, else columns
named after the body points themselves.  The build's `unit=` and `up=` options override the
mapping's.

Sniffing: the marker line, or a header with a time/frame column and at least three complete
x/y/z triplets *and* a mapping file beside it; so other CSVs are never taken for joint CSVs.
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from animgan.adapters import csv_text
from animgan.adapters import markersets as ms
from animgan.adapters.base import (
    Adapter,
    AdapterError,
    Source,
    is_file,
    load_joint_map,
    read_head,
    read_source,
    register,
)
from animgan.adapters.labels import label_files, labels_for, provenance
from animgan.core import jsonsafe
from animgan.core.motion import Take
from animgan.core.units import LENGTH_UNITS, detect_unit
from animgan.ops import retarget

MARKER = "# animgan joint-csv"
FOLDER_MAPPING = "joints.json"
MAX_BYTES = 2 * 1024**3
MAX_MAPPING_BYTES = 1 << 20
_COORD = re.compile(r"^(.+?)[_. ]([xyzXYZ])$")
_TIME = {"time", "time (s)", "time(s)", "t", "timestamp", "seconds", "time_s"}
_FRAME = {"frame", "frames", "frame#", "index", "frame_index"}


def mapping_path(path: Path) -> Path | None:
    for cand in (
        path.with_name(path.name + ".mapping.json"),
        path.with_suffix(".mapping.json"),
        path.parent / FOLDER_MAPPING,
    ):
        if is_file(cand):
            return cand
    return None


def _triplets(header: list[str]) -> dict[str, dict[str, int]]:
    """joint -> {"x": col, "y": col, "z": col} for complete triplets, in header order."""
    out: dict[str, dict[str, int]] = {}
    for j, h in enumerate(header):
        m = _COORD.match(h.strip())
        if m:
            out.setdefault(m.group(1), {}).setdefault(m.group(2).lower(), j)
    return {k: v for k, v in out.items() if len(v) == 3}


def _header_line(lines: Iterable[str], path: Path | None = None) -> tuple[int, list[str], bool]:
    """(0-based header line, header cells, marker seen): skips the marker and '#' comments."""
    marked = False
    for i, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        if s.lower().startswith(MARKER):
            marked = True
            continue
        if s.startswith("#"):
            continue
        return i, csv_text.csv_cells(s, path), marked
    return -1, [], marked


def sniff(path: Path) -> bool:
    head = read_head(path, 16384).decode("utf-8-sig", errors="replace")
    lines = head.splitlines()[:40]
    if lines and lines[0].strip().lower().startswith(MARKER):
        return True
    _, header, _ = _header_line(lines)
    keys = {h.strip().lower() for h in header}
    if not (keys & (_TIME | _FRAME)) or len(_triplets(header)) < 3:
        return False
    return mapping_path(path) is not None


def load_mapping(path: Path) -> dict:
    mp = mapping_path(path)
    if mp is None:
        return {}
    data = _load_json(mp, path)
    if not isinstance(data, dict):
        raise AdapterError(path, f"mapping {mp.name}: a JSON object is expected")
    joints = data.get("joints")
    if isinstance(joints, str):  # a shared joint table, named relative to this folder
        joints = _load_json(ms.safe_sidecar(path.parent, joints, path), path)
    if joints is not None and not (
        isinstance(joints, dict) and all(isinstance(k, str) and isinstance(v, str) for k, v in joints.items())
    ):
        raise AdapterError(path, f"mapping {mp.name}: 'joints' must map body points to column names")
    out = dict(data)
    out["joints"] = joints
    out["_file"] = mp.name
    return out


def _load_json(p: Path, path: Path):
    try:
        if p.stat().st_size > MAX_MAPPING_BYTES:
            raise AdapterError(path, f"mapping {p.name} is over {MAX_MAPPING_BYTES} bytes")
        return jsonsafe.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, jsonsafe.BadJSON) as e:
        raise AdapterError(path, f"mapping {p.name}: {str(e)[:120]}") from None


def read_joint_csv(
    path: Path,
    unit: str | None = None,
    up: str | None = None,
    joint_map: str | Path | None = None,
    fps: float | None = None,
    src: Source | None = None,
) -> tuple[dict, np.ndarray, float, dict]:
    """(canonical points (m, Y up), times, fps, info) of the file, or of `src` (its bytes as read once)."""
    mapping = load_mapping(path)
    if joint_map and not mapping.get("joints"):  # the file's own mapping is the more specific
        try:
            mapping["joints"] = load_joint_map(joint_map)
        except (OSError, ValueError) as e:
            raise AdapterError(path, f"joint mapping {Path(joint_map).name}: {e}") from None
    text = (src or read_source(path, limit=MAX_BYTES)).text()
    # Lines up to the header (of the first 64), length-checked and read by position: splitting
    # the text copied all of it.  `ends`: where each line read ends.
    ends: list[int] = []

    def lines() -> Iterator[str]:
        for line, nl in itertools.islice(csv_text.head_lines(path, text), 64):
            ends.append(nl)
            yield line

    h, header, _ = _header_line(lines(), path)
    if h < 0:
        raise AdapterError(path, "joint CSV: no header row")
    trip = _triplets(header)
    names = [c.strip().lower() for c in header]
    tcol = next((j for j, c in enumerate(names) if c in _TIME), None)
    fcol = next((j for j, c in enumerate(names) if c in _FRAME), None)
    joints = mapping.get("joints") or {n: n for n in retarget.BODY_POINTS}
    unknown = [k for k in joints if k not in retarget.BODY_POINTS]
    if unknown:
        raise AdapterError(
            path,
            f"joint CSV mapping names unknown body points: {', '.join(unknown[:8])} "
            f"(known: {', '.join(retarget.BODY_POINTS)})",
        )
    lookup = {k.lower(): v for k, v in trip.items()}
    cols = {bp: lookup[j.lower()] for bp, j in joints.items() if j.lower() in lookup}
    miss = [n for n in retarget.REQUIRED if n not in cols]
    if miss:
        raise AdapterError(
            path,
            f"joint CSV: no x/y/z columns for {', '.join(miss)}"
            f" (mapped from {', '.join(joints.get(n, n) for n in miss[:6])})",
        )
    start = min(ends[h] + 1, len(text))
    # cheap first: a line too long (or with too many cells) for the header is refused before numpy
    csv_text.check_data_lines(path, text, start, len(text), len(header), h + 2)
    data = csv_text.numeric_block(path, text, h + 2, n_cols=len(header), start=start)
    rate = fps or mapping.get("fps")
    try:
        rate = float(rate) if rate is not None else None
    except (TypeError, ValueError):
        raise AdapterError(path, f"joint CSV: fps {rate!r} is not a number") from None
    if tcol is None and fcol is None and rate is None:
        raise AdapterError(path, "joint CSV: no time or frame column and no fps")
    stamps = (
        data[:, tcol]
        if tcol is not None
        else ((data[:, fcol] - data[0, fcol]) / rate if fcol is not None and rate else None)
    )  # frame gaps kept
    times, rate = ms.frame_times(path, len(data), rate, stamps)
    pts = {bp: data[:, [c["x"], c["y"], c["z"]]] for bp, c in cols.items()}
    unit = unit or mapping.get("units")
    if unit:
        scale = ms.unit_scale(path, str(unit))
    else:
        legs = np.linalg.norm(pts["LeftLeg"] - pts["LeftUpLeg"], axis=1) + np.linalg.norm(
            pts["LeftFoot"] - pts["LeftLeg"], axis=1
        )
        legs = legs[np.isfinite(legs)]  # nanmedian warned "All-NaN slice" on the console for none
        leg = float(np.median(legs)) if legs.size else float("nan")
        if not np.isfinite(leg) or leg <= 0:
            raise AdapterError(path, "joint CSV: legs have no length; cannot detect the unit")
        unit = detect_unit(float(leg))
        scale = LENGTH_UNITS[unit]
    pts = {k: v * scale for k, v in pts.items()}
    pts, axis = ms.orient(path, pts, up or mapping.get("up"), "y")
    ms.check_points(path, pts)
    info = {"unit": unit, "up_axis": axis, "mapping": mapping.get("_file"), "columns": {bp: joints[bp] for bp in cols}}
    return pts, times, rate, info


def read_takes(
    path: str | Path,
    unit: str | None = None,
    up: str | None = None,
    joint_map: str | Path | None = None,
    fps: float | None = None,
    **_: object,
) -> Iterator[Take]:
    """Adapter entry point: one joint CSV -> one take."""
    path = Path(path)
    src = read_source(path, limit=MAX_BYTES)
    pts, times, rate, info = read_joint_csv(path, unit=unit, up=up, joint_map=joint_map, fps=fps, src=src)
    sha = src.sha256
    del src
    lab = labels_for(path)
    prov = provenance("joint_csv", path, sha, lab, {**info, "source_frames": len(times)})
    yield Take(points=pts, times=times, source_fps=rate, provenance=prov, warnings=list(lab["warnings"]))


def companions(path: Path) -> list[Path]:
    """The label files, every mapping candidate, and the joint table the mapping in use names."""
    files = label_files(path) + [
        path.with_name(path.name + ".mapping.json"),
        path.with_suffix(".mapping.json"),
        path.parent / FOLDER_MAPPING,
    ]
    mp = mapping_path(path)
    try:
        joints = (
            jsonsafe.loads(mp.read_text(encoding="utf-8")).get("joints")
            if mp and mp.stat().st_size <= MAX_MAPPING_BYTES
            else None
        )
    except (OSError, ValueError, AttributeError):  # the read refuses a bad mapping by name
        joints = None
    if isinstance(joints, str):
        try:
            files.append(ms.safe_sidecar(path.parent, joints, path))
        except AdapterError:
            pass  # the read refuses it
    return files


ADAPTER = register(Adapter(name="joint_csv", extensions=(".csv",), read=read_takes, sniff=sniff, companions=companions))
