"""C3D marker files read safely: the header and parameter section checked, then ezc3d in a forked child.

C3D is read with ezc3d (a maintained C++ reader with Python bindings): POINT:LABELS, POINT:RATE,
POINT:UNITS and the point data (gaps as NaN).  Subject widths Nexus stores in the PROCESSING group
(LKneeWidth, RAnkleWidth, LElbowWidth, MarkerDiameter, in mm) are used when present.  The C++
reader trusts every length, offset and type in the file, so the header and the parameter records
are walked here first, and ezc3d runs in a child process whose crash or hang costs only that file.
"""

from __future__ import annotations

import os
import re
import struct
from pathlib import Path

import numpy as np

from animgan.adapters.base import AdapterError
from animgan.ops.plugin_gait import Measurements

MAX_C3D_VALUES = 400_000_000  # points x frames x 4, checked from the header first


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


def read_c3d(path: Path) -> tuple[list[str], np.ndarray, float, str, Measurements]:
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


def _measurements(params: dict) -> Measurements:
    """Nexus subject widths (PROCESSING group, mm) -> metres; absent ones stay None (estimated)."""
    meas = Measurements.unknown()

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
