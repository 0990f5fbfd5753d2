"""Vicon Nexus CSV (Trajectories section) and C3D marker files -> Plug-in Gait joint centres.

Nexus CSV (docs/formats.md#vicon-nexus-csv): sections separated by a blank line, each a title line (Trajectories,
Devices, Model Outputs, Joints, ...), a rate line, a names line ("Subject:LASI" every third
cell), the coordinate labels (Frame, Sub Frame, X, Y, Z, ...), a units line, then data; empty
cells are gaps.  Only the Trajectories section is used (markers; devices sample faster).

C3D is read with ezc3d (`animgan.adapters.c3d_file`, which checks the file before the C++ reader
sees it): POINT:LABELS, POINT:RATE, POINT:UNITS and the point data (gaps as NaN).  Subject widths
Nexus stores in the PROCESSING group (LKneeWidth, RAnkleWidth, LElbowWidth, MarkerDiameter, in
mm) are used when present.

Markers become joint centres through `ops.plugin_gait.plugin_gait_points` (one cited rule per joint);
a file without a full-body Plug-in Gait subject is refused, naming the markers it lacks.  Labs
are usually Z up; the axis is detected (head above feet) unless `up=` is given.
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path
from typing import Iterator

import numpy as np

from animgan.adapters import csv_text
from animgan.adapters import markersets as ms
from animgan.adapters.base import Adapter, AdapterError, Source, read_head, read_source, register
from animgan.adapters.c3d_file import read_c3d, sniff_c3d
from animgan.adapters.labels import label_files, labels_for, provenance
from animgan.core import limits
from animgan.core.files import sha256_file
from animgan.core.motion import Take

SECTIONS = ("Trajectories", "Devices", "Model Outputs", "Joints", "Segments", "Global Angle")
MAX_BYTES = 2 * 1024**3


# ------------------------------------------------------------------------------------ Nexus CSV
def sniff_csv(path: Path) -> bool:
    """A section title alone on the first line, then a number (the rate) on the second."""
    head = read_head(path, 4096).decode("utf-8-sig", errors="replace")
    lines = head.splitlines()
    if len(lines) < 3:
        return False
    title = lines[0].split(",")[0].strip()
    if not any(title == s or title.startswith(s + " ") for s in SECTIONS):
        return False
    if lines[0].replace(",", "").strip() != title:
        return False
    rate = lines[1].split(",")[0].strip()
    try:
        return float(rate) > 0
    except ValueError:
        return False


_BLANK = re.compile(r"^[ ,\t]*\r?$", re.MULTILINE)


def read_nexus_csv(path: Path, src: Source | None = None) -> tuple[list[str], np.ndarray, float, str, np.ndarray]:
    """(marker labels, xyz (T, n, 3) file units, rate, unit word, frame numbers) of the file, or of
    `src` (its bytes as read once).

    Sections are found with regular expressions over the whole text, not a loop over lines."""
    text = (src or read_source(path, limit=MAX_BYTES)).text()
    m = re.search(r"^Trajectories[ ,\t]*\r?$", text, re.MULTILINE)
    if m is None:
        titles = re.findall(r"^([A-Z][A-Za-z ]+?)[ ,\t]*\r?$", text[: 1 << 20], re.MULTILINE)
        raise AdapterError(path, f"Vicon CSV: no Trajectories section (sections: {', '.join(titles) or 'none'})")
    # the section's next five lines, length-checked before anything splits them (slicing the text
    # after the title copied the whole file, twice)
    head = list(itertools.islice(csv_text.head_lines(path, text, m.end()), 5))
    if len(head) < 5 or head[4][1] >= len(text):
        raise AdapterError(path, "Vicon CSV: Trajectories section has no data rows")
    rate_line, names_line, coords_line, units_line = (h.rstrip("\r") for h, _ in head[1:5])
    first = text.count("\n", 0, m.start()) + 1  # 1-based file line of the title
    try:
        rate = float(rate_line.split(",")[0])
    except ValueError:
        raise AdapterError(path, f"Vicon CSV: rate line {rate_line[:30]!r} is not a number") from None
    names = names_line.split(",")
    coords = [c.strip().upper() for c in coords_line.split(",")]
    units = [c.strip() for c in units_line.split(",")]
    if coords[:2] != ["FRAME", "SUB FRAME"]:
        raise AdapterError(path, f"Vicon CSV: line {first + 3} should start 'Frame,Sub Frame'")
    labels, cols = [], []
    for j in range(2, len(coords) - 2):
        name = names[j].strip() if j < len(names) else ""
        if name and coords[j : j + 3] == ["X", "Y", "Z"]:
            labels.append(name)
            cols.append([j, j + 1, j + 2])
    if not labels:
        raise AdapterError(path, "Vicon CSV: Trajectories names no markers")
    unit_words = {units[c[0]] for c in cols if c[0] < len(units) and units[c[0]]}
    if len(unit_words) > 1:
        raise AdapterError(path, f"Vicon CSV: mixed marker units {sorted(unit_words)}")
    start = head[4][1] + 1
    end = _BLANK.search(text, start)  # the section ends at a blank line
    stop = end.start() if end else len(text)
    # cheap first: a line too long (or with too many cells) for the named columns is refused
    # before numpy parses it
    csv_text.check_data_lines(path, text, start, stop, len(coords), first + 5)
    data = csv_text.numeric_block(path, text, first + 5, start=start, end=stop)
    if data.shape[1] < len(coords):
        data = np.pad(data, ((0, 0), (0, len(coords) - data.shape[1])), constant_values=np.nan)
    elif data.shape[1] > len(coords):
        raise AdapterError(path, f"Vicon CSV: data rows have {data.shape[1]} columns, the header {len(coords)}")
    return labels, data[:, np.array(cols)], rate, (unit_words.pop() if unit_words else "mm"), data[:, 0]


# ---------------------------------------------------------------------------------------- takes
def _takes(path: Path, fmt: str, labels, xyz, rate, unit_word, meas, unit, up, sha: str) -> Iterator[Take]:
    why = limits.rate_problem(rate)
    if why:
        raise AdapterError(path, f"{fmt}: {why}")
    scale = ms.unit_scale(path, unit or unit_word)
    _check_markers(path, fmt, labels, xyz, scale)
    found = ms.pig_takes_points(path, labels, xyz, scale, meas)
    times = np.arange(len(xyz)) / rate
    lab = labels_for(path)
    group = sha[:16] if len(found) > 1 else None
    for k, (subj, pts) in enumerate(found):
        pts, axis = ms.orient(path, pts, up, "z")  # labs are usually Z up
        ms.check_points(path, pts)
        prov = provenance(
            "vicon" if fmt == "Vicon CSV" else "c3d",
            path,
            sha,
            lab,
            {
                "format": fmt,
                "marker_set": "plug-in-gait",
                "up_axis": axis,
                "unit": unit or unit_word,
                "source_frames": len(times),
                "markers": len(labels),
            },
            subject=lab["subject"] or subj or None,
            track=k,
            group_id=group,
        )
        yield Take(points=pts, times=times, source_fps=float(rate), provenance=prov, warnings=list(lab["warnings"]))


def _check_markers(path: Path, fmt: str, labels: list[str], xyz: np.ndarray, scale: float) -> None:
    """Refuse a marker coordinate beyond limits.MAX_POSITION_M before the joint-centre rules
    square and cross it: corrupt numbers (1e308) overflowed there, and numpy's warnings reached
    the console, before check_points refused the joints they made."""
    at = limits.first_over(xyz, limits.MAX_POSITION_M / scale)
    if at is not None:
        frame, marker = at[0], at[1]
        raise AdapterError(
            path,
            f"{fmt}: frame {frame}: marker {labels[marker]} at {xyz[at]:g} file units lies over "
            f"{limits.MAX_POSITION_M:g} m from the origin (corrupt data or wrong unit)",
        )


def read_takes_csv(path: str | Path, unit: str | None = None, up: str | None = None, **_: object) -> Iterator[Take]:
    """Adapter entry point: a Nexus CSV -> one take per Plug-in Gait subject."""
    path = Path(path)
    src = read_source(path, limit=MAX_BYTES)
    labels, xyz, rate, unit_word, _frames = read_nexus_csv(path, src)
    sha = src.sha256
    del src
    yield from _takes(path, "Vicon CSV", labels, xyz, rate, unit_word, None, unit, up, sha)


def read_takes_c3d(path: str | Path, unit: str | None = None, up: str | None = None, **_: object) -> Iterator[Take]:
    """Adapter entry point: a C3D file -> one take per Plug-in Gait subject."""
    path = Path(path)
    labels, xyz, rate, unit_word, meas = read_c3d(path)  # ezc3d reads the file by its path:
    # the build's before-and-after stat of the file guards against a rewrite during that read
    yield from _takes(path, "C3D", labels, xyz, rate, unit_word, meas, unit, up, sha256_file(path))


ADAPTER = register(
    Adapter(name="vicon", extensions=(".csv",), read=read_takes_csv, sniff=sniff_csv, companions=label_files)
)
ADAPTER_C3D = register(
    Adapter(name="c3d", extensions=(".c3d",), read=read_takes_c3d, sniff=sniff_c3d, companions=label_files)
)
