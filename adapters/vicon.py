"""Vicon Nexus CSV (Trajectories section) and C3D marker files -> Plug-in Gait joint centres.

Nexus CSV (docs/formats.md#vicon-nexus-csv): sections separated by a blank line, each a title line (Trajectories,
Devices, Model Outputs, Joints, ...), a rate line, a names line ("Subject:LASI" every third
cell), the coordinate labels (Frame, Sub Frame, X, Y, Z, ...), a units line, then data; empty
cells are gaps.  Only the Trajectories section is used (markers; devices sample faster).

C3D is read with ezc3d (a maintained C++ reader with Python bindings): POINT:LABELS, POINT:RATE,
POINT:UNITS and the point data (gaps as NaN).  Subject widths Nexus stores in the PROCESSING group
(LKneeWidth, RAnkleWidth, LElbowWidth, MarkerDiameter, in mm) are used when present.

Markers become joint centres through `markersets.plugin_gait_points` (one cited rule per joint);
a file without a full-body Plug-in Gait subject is refused, naming the markers it lacks.  Labs
are usually Z up; the axis is detected (head above feet) unless `up=` is given.
"""

from __future__ import annotations

import itertools
import os
import re
import struct
from pathlib import Path
from typing import Iterator

import numpy as np

from animgan.adapters import markersets as ms
from animgan.adapters.base import Adapter, AdapterError, Source, read_head, read_source, register
from animgan.adapters.bvh import label_files, labels_for
from animgan.core.files import sha256_file
from animgan.core.motion import Provenance, Take

SECTIONS = ("Trajectories", "Devices", "Model Outputs", "Joints", "Segments", "Global Angle")
MAX_BYTES = 2 * 1024**3
MAX_C3D_VALUES = 400_000_000  # points x frames x 4, checked from the header first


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
    head = list(itertools.islice(ms.head_lines(path, text, m.end()), 5))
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
    ms.check_data_lines(path, text, start, stop, len(coords), first + 5)
    data = ms.numeric_block(path, text, first + 5, start=start, end=stop)
    if data.shape[1] < len(coords):
        data = np.pad(data, ((0, 0), (0, len(coords) - data.shape[1])), constant_values=np.nan)
    elif data.shape[1] > len(coords):
        raise AdapterError(path, f"Vicon CSV: data rows have {data.shape[1]} columns, the header {len(coords)}")
    return labels, data[:, np.array(cols)], rate, (unit_words.pop() if unit_words else "mm"), data[:, 0]


# ------------------------------------------------------------------------------------------ C3D
def sniff_c3d(path: Path) -> bool:
    """C3D: the header's second byte is 0x50, the format's key."""
    try:
        with open(path, "rb") as f:
            head = f.read(2)
    except OSError:
        return False
    return len(head) == 2 and head[1] == 0x50


def _c3d_header(path: Path) -> tuple[int, int]:
    """(points, frames) from the 512-byte header, before the library allocates anything.

    The byte order comes from the processor type in the parameter section's fourth byte
    (84 Intel, 85 DEC: little-endian; 86 MIPS: big-endian)."""
    size = os.path.getsize(path)
    if size < 512:
        raise AdapterError(path, f"C3D: {size} bytes is shorter than the 512-byte header")
    with open(path, "rb") as f:
        head = f.read(512)
        f.seek(max(head[0] - 1, 0) * 512)
        par = f.read(4)
    if len(par) < 4 or par[3] not in (84, 85, 86):
        raise AdapterError(path, "C3D: no parameter section (unknown processor type)")
    order = ">" if par[3] == 86 else "<"
    n_pts, _n_an, first, last = struct.unpack(order + "HHHH", head[2:10])
    frames = last - first + 1
    if frames <= 0:
        raise AdapterError(path, f"C3D: header frames {first}..{last} are empty")
    if frames * n_pts * 4 > MAX_C3D_VALUES:
        raise AdapterError(path, f"C3D: {n_pts} points x {frames} frames exceeds the value limit")
    _check_c3d_parameters(path, max(head[0] - 1, 0) * 512, order)
    return n_pts, frames


_C3D_TYPE_BYTES = {-1: 1, 1: 1, 2: 2, 4: 4}  # char, byte, int16, float


def _c3d_fail(path, reason: str):
    raise AdapterError(path, f"C3D: damaged parameter section ({reason})")


def _check_c3d_parameters(path: Path, start: int, order: str) -> None:
    """Walk the parameter section's records before ezc3d does: the C++ reader trusts every length,
    offset and type byte there, and a damaged one makes it read out of bounds (segfault) or loop.
    Every record must lie inside the section, offsets must move forward, types and dimensions must
    be valid, and each parameter must belong to a declared group."""
    with open(path, "rb") as f:
        f.seek(start)
        sec = f.read(4)
        if len(sec) < 4 or sec[2] == 0:
            _c3d_fail(path, "no parameter blocks")
        sec += f.read(sec[2] * 512 - 4)
    if len(sec) < 4 + 2:
        _c3d_fail(path, "the file ends inside it")
    i8 = lambda k: sec[k] - 256 if sec[k] > 127 else sec[k]  # noqa: E731
    groups: dict[int, str] = {}  # group id -> name
    members: set[int] = set()  # group ids that parameters name
    pos, n = 4, len(sec)
    params: list[tuple[int, str, int, tuple[int, ...], int]] = []
    while True:
        if pos + 2 > n:
            _c3d_fail(path, f"records run past the section's end at byte {pos}")
        name_len, gid = abs(i8(pos)), i8(pos + 1)
        if name_len == 0:
            break  # the end marker
        if gid in (0, -128):
            _c3d_fail(path, f"record at byte {pos} has group id {gid}")
        at = pos + 2 + name_len  # the offset-to-next field
        if at + 2 > n:
            _c3d_fail(path, f"record at byte {pos} runs past the section's end")
        off = struct.unpack_from(order + "h", sec, at)[0]
        body = at + 2
        name = sec[pos + 2 : at].decode("latin-1").strip().upper()
        if gid < 0:  # a group: description only
            if -gid in groups or name in groups.values():
                _c3d_fail(path, f"group {name!r} (id {-gid}) declared twice")
            groups[-gid] = name
            end = body + 1 + (sec[body] if body < n else n)
        else:
            members.add(gid)
            if body + 2 > n or i8(body) not in _C3D_TYPE_BYTES:
                _c3d_fail(path, f"parameter at byte {pos} has data type {i8(body) if body < n else '?'}")
            ndim = sec[body + 1]
            if body + 2 + ndim > n:
                _c3d_fail(path, f"parameter at byte {pos} has {ndim} dimensions past the section's end")
            dims = tuple(sec[body + 2 : body + 2 + ndim])
            params.append((gid, name, i8(body), dims, body + 2 + ndim))
            size = abs(i8(body)) * int(np.prod(list(dims), dtype=np.int64))
            end = body + 2 + ndim + size
            end = end + 1 + sec[end] if end < n else n + 1
        if end > n:
            _c3d_fail(path, f"record at byte {pos} is longer than the section")
        if off == 0:
            break  # the last record
        nxt = at + off
        if off < 0 or nxt < end - 1 or nxt > n:
            _c3d_fail(path, f"record at byte {pos} points to byte {nxt} (outside the section or backwards)")
        pos = nxt
    if members - set(groups):
        _c3d_fail(path, f"parameters of undeclared group(s) {sorted(members - set(groups))}")
    seen: dict[tuple[str, str], tuple[int, tuple[int, ...], int]] = {}
    for gid, name, kind, dims, data_at in params:
        key = (groups[gid], name)
        if key in seen:
            _c3d_fail(path, f"{key[0]}:{name} declared twice")
        seen[key] = (kind, dims, data_at)
        want = _C3D_EXPECTED.get(key)
        if want is None:
            continue
        kinds, shape = want
        count = int(np.prod(list(dims), dtype=np.int64))
        # ezc3d reads these with fixed types and shapes: another one is read out of bounds
        if kind not in kinds or (shape == "scalar" and count != 1) or (shape == "text" and len(dims) > 2):
            _c3d_fail(path, f"{key[0]}:{name} has type {kind} and dimensions {list(dims)}")
    for group in ("POINT", "ANALOG"):  # ezc3d indexes the labels by the USED count
        if (group, "USED") not in seen:
            continue
        used = struct.unpack_from(order + "H", sec, seen[(group, "USED")][2])[0]
        labels = [v for k, v in seen.items() if k[0] == group and re.fullmatch(r"LABELS\d*", k[1])]
        have = sum((d[1] if len(d) == 2 else 1) for _, d, _ in labels)
        if have < used:
            _c3d_fail(path, f"{group}:USED is {used} but the labels name {have}")


# (group, parameter) -> (allowed data types, shape) for what the reader relies on
_C3D_EXPECTED = {
    ("POINT", "USED"): ({2}, "scalar"),
    ("POINT", "FRAMES"): ({2, 4}, "scalar"),
    ("POINT", "DATA_START"): ({2}, "scalar"),
    ("POINT", "SCALE"): ({4}, "scalar"),
    ("POINT", "RATE"): ({4}, "scalar"),
    ("POINT", "LABELS"): ({-1}, "text"),
    ("POINT", "DESCRIPTIONS"): ({-1}, "text"),
    ("POINT", "UNITS"): ({-1}, "text"),
    ("ANALOG", "USED"): ({2}, "scalar"),
    ("ANALOG", "RATE"): ({4}, "scalar"),
    ("ANALOG", "GEN_SCALE"): ({4}, "scalar"),
    ("ANALOG", "LABELS"): ({-1}, "text"),
    ("ANALOG", "SCALE"): ({4}, "any"),
    ("ANALOG", "OFFSET"): ({2}, "any"),
    ("ANALOG", "UNITS"): ({-1}, "text"),
    ("ANALOG", "DESCRIPTIONS"): ({-1}, "text"),
}


def _param(params: dict, group: str, name: str):
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return None


C3D_TIMEOUT_S = 120.0  # ezc3d reads a large file in seconds; longer means it is stuck


def _ezc3d_child(path: str, conn) -> None:
    """In a child process: read with ezc3d and send back only plain values (see read_c3d)."""
    try:
        import ezc3d

        c = ezc3d.c3d(path)
        params = {
            g: {
                k: {"value": np.asarray(v["value"]).tolist() if isinstance(v, dict) and "value" in v else None}
                for k, v in c["parameters"][g].items()
                if isinstance(v, dict)
            }
            for g in ("POINT", "PROCESSING")
            if g in c["parameters"]
        }
        conn.send(
            (
                "ok",
                params,
                np.asarray(c["data"]["points"], dtype=np.float64),
                float(c["header"]["points"].get("frame_rate", 0.0)),
            )
        )
    except ImportError:
        conn.send(("error", "C3D needs the ezc3d package (pip install ezc3d==1.7.2)"))
    except Exception as e:  # noqa: BLE001 - the C++ reader's errors arrive under several types
        conn.send(("error", f"C3D: unreadable ({str(e)[:120]})"))
    finally:
        conn.close()


def _ezc3d_isolated(path: Path, timeout_s: float = C3D_TIMEOUT_S):
    """ezc3d in a forked child: the C++ reader trusts the file's lengths, types and offsets, and
    some damaged files make it segfault or loop; that must cost this file, not the build."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_ezc3d_child, args=(str(path), send), daemon=True)
    proc.start()
    send.close()
    try:
        if not recv.poll(timeout_s):
            raise AdapterError(path, f"C3D: the reader did not finish in {timeout_s:g} s (damaged file?)")
        try:
            msg = recv.recv()
        except EOFError:
            raise AdapterError(
                path, "C3D: the reader crashed on this file (damaged parameter or data section)"
            ) from None
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join()
        recv.close()
    if msg[0] != "ok":
        raise AdapterError(path, msg[1])
    return msg[1], msg[2], msg[3]


def read_c3d(path: Path) -> tuple[list[str], np.ndarray, float, str, ms.Measurements]:
    """(labels, xyz (T, n, 3) file units, rate, unit word, subject measurements)."""
    _, header_frames = _c3d_header(path)
    params, pts, header_rate = _ezc3d_isolated(path)
    if pts.ndim != 3 or pts.shape[1] == 0 or pts.shape[2] == 0:
        raise AdapterError(path, "C3D: no point data")
    if pts.shape[2] < header_frames:  # ezc3d stops at the end of the file without a word
        raise AdapterError(path, f"C3D: truncated: header says {header_frames} frames, file holds {pts.shape[2]}")
    try:
        labels = [str(x) for x in (_param(params, "POINT", "LABELS") or [])]
        if len(labels) < pts.shape[1]:
            labels += [f"*{i}" for i in range(len(labels), pts.shape[1])]
        rate = _param(params, "POINT", "RATE")
        rate = float(rate[0]) if rate is not None and len(rate) else header_rate
        unit = _param(params, "POINT", "UNITS")
        unit = (str(unit[0]) if unit else "mm").strip() or "mm"
        meas = _measurements(params)
    except (TypeError, ValueError, IndexError) as e:
        raise AdapterError(path, f"C3D: POINT parameters of unexpected types ({e})") from None
    xyz = np.transpose(pts[:3], (2, 1, 0))  # (T, n, 3)
    if np.isinf(xyz).any():
        raise AdapterError(path, "C3D: infinite coordinates")
    return labels[: pts.shape[1]], xyz, rate, unit, meas


def _measurements(params: dict) -> ms.Measurements:
    """Nexus subject widths (PROCESSING group, mm) -> metres; absent ones stay None (estimated)."""
    meas = ms.Measurements.unknown()

    def get(name):
        v = _param(params, "PROCESSING", name)
        try:
            x = float(v[0]) / 1000.0
        except (TypeError, ValueError, IndexError):
            return None
        return x if 0.005 < x < 0.5 else None

    for s in "LR":
        meas.knee_width[s] = get(f"{s}KneeWidth")
        meas.ankle_width[s] = get(f"{s}AnkleWidth")
        meas.elbow_width[s] = get(f"{s}ElbowWidth")
    d = get("MarkerDiameter")
    if d:
        meas.marker_diameter = d
    return meas


# ---------------------------------------------------------------------------------------- takes
def _takes(path: Path, fmt: str, labels, xyz, rate, unit_word, meas, unit, up, sha: str) -> Iterator[Take]:
    if not np.isfinite(rate) or rate <= 0 or rate > 10000:
        raise AdapterError(path, f"{fmt}: frame rate {rate!r} is not usable")
    scale = ms.unit_scale(path, unit or unit_word)
    found = ms.pig_takes_points(path, labels, xyz, scale, meas)
    times = np.arange(len(xyz)) / rate
    lab = labels_for(path)
    group = sha[:16] if len(found) > 1 else None
    for k, (subj, pts) in enumerate(found):
        pts, axis = ms.orient(path, pts, up, "z")  # labs are usually Z up
        ms.check_points(path, pts)
        prov = Provenance(
            source="vicon" if fmt == "Vicon CSV" else "c3d",
            dataset=lab["dataset"],
            source_path=str(path),
            source_sha256=sha,
            label=lab["label"],
            style=lab["style"],
            subject=lab["subject"] or subj or None,
            text=lab["text"],
            tags=lab["tags"],
            track=k,
            group_id=group,
            meta={
                **lab["meta"],
                "format": fmt,
                "marker_set": "plug-in-gait",
                "up_axis": axis,
                "unit": unit or unit_word,
                "source_frames": len(times),
                "markers": len(labels),
            },
        )
        yield Take(points=pts, times=times, source_fps=float(rate), provenance=prov)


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
