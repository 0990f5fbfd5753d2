"""OptiTrack Motive CSV export (Format Version 1.2x): skeleton bones, rigid bodies, markers.

Layout (docs/formats.md#optitrack-motive-csv): row 1 holds key,value pairs (Format Version, Export
Frame Rate, Rotation Type, Length Units, Coordinate Space, ...); then header rows named by their
second cell (Type, Name, ID, Parent - found by label, not by row number); an unlabelled row of Rotation / Position /
Mean Marker Error / Marker Quality; the column-label row starting "Frame"; then data, empty cells
for missing samples.

A skeleton's bone positions are its joint positions (a bone's origin is its proximal joint), so
bones map straight onto the canonical body points.  In Global coordinate space a bone's rotation
is its world orientation, with the calibration T-pose (facing +Z, Y up, left +X) as identity:
checked on the real export in shared data (hip +Z matches the pelvis' forward, LUArm +X the upper
arm, LThigh -Y the thigh, to 0.1 degree), so head yaw and hand roll come from the quaternions.
Euler rotation types give positions only (their convention is unverified).  Marker-only exports
are read when the markers are a full-body Plug-in Gait set (Motive's "Conventional" marker sets
use those names); rigid-body-only exports when the rigid bodies are named as body segments.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.adapters import csv_text
from animgan.adapters import markersets as ms
from animgan.adapters.base import Adapter, AdapterError, Source, read_head, read_source, register
from animgan.adapters.labels import label_files, labels_for, provenance
from animgan.core.motion import Take
from animgan.core.units import LENGTH_UNITS, detect_unit
from animgan.ops import retarget

HEADER_LABELS = ("Type", "Name", "ID", "Parent")
# Motive bone names (Baseline / Motive convention), and the FBX and Unreal conventions Motive 3
# can export, -> canonical body points.
BONES = {
    "hip": "Hips",
    "hips": "Hips",
    "pelvis": "Hips",
    "ab": "Spine",
    "spine": "Spine",
    "spine_01": "Spine",
    "chest": "Chest",
    "spine1": "Chest",
    "spine_02": "Chest",
    "neck": "Neck",
    "neck_01": "Neck",
    "head": "Head",
    "lshoulder": "LeftShoulder",
    "luarm": "LeftArm",
    "lfarm": "LeftForeArm",
    "lhand": "LeftHand",
    "lthigh": "LeftUpLeg",
    "lshin": "LeftLeg",
    "lfoot": "LeftFoot",
    "ltoe": "LeftToeBase",
    "leftshoulder": "LeftShoulder",
    "leftarm": "LeftArm",
    "leftforearm": "LeftForeArm",
    "lefthand": "LeftHand",
    "leftupleg": "LeftUpLeg",
    "leftleg": "LeftLeg",
    "leftfoot": "LeftFoot",
    "lefttoebase": "LeftToeBase",
    "clavicle_l": "LeftShoulder",
    "upperarm_l": "LeftArm",
    "lowerarm_l": "LeftForeArm",
    "hand_l": "LeftHand",
    "thigh_l": "LeftUpLeg",
    "calf_l": "LeftLeg",
    "foot_l": "LeftFoot",
    "ball_l": "LeftToeBase",
}
for _k, _v in list(BONES.items()):
    if _v.startswith("Left"):
        _right = "Right" + _v[4:]
        if _k.startswith("left"):
            BONES["right" + _k[4:]] = _right
        elif _k.endswith("_l"):
            BONES[_k[:-2] + "_r"] = _right
        elif _k.startswith("l"):
            BONES["r" + _k[1:]] = _right
MAX_BYTES = 2 * 1024**3


def sniff(path: Path) -> bool:
    """A Motive CSV's first cell is "Format Version" (after an optional BOM)."""
    return read_head(path, 64).lstrip(b"\xef\xbb\xbf").startswith(b"Format Version,")


# ------------------------------------------------------------------------------------- parse
def _split_header(path, text: str) -> tuple[dict[str, str], dict[str, list[str]], int, int]:
    """(row-1 key/values, labelled header rows incl. "kind" and "axis", 0-based first data line,
    the data's first character).  Lines come from csv_text.head_lines: length-checked, not split off
    the whole text."""
    lines = itertools.islice(csv_text.head_lines(path, text), 63)
    meta_row = csv_text.csv_cells(next(lines)[0].rstrip("\r"), path)
    meta = {meta_row[i].strip(): meta_row[i + 1].strip() for i in range(0, len(meta_row) - 1, 2) if meta_row[i].strip()}
    rows: dict[str, list[str]] = {}
    for k, (line, nl) in enumerate(lines, start=1):
        cells = csv_text.csv_cells(line.rstrip("\r"), path)
        if not any(c.strip() for c in cells):
            continue
        first = cells[0].strip()
        label = cells[1].strip() if len(cells) > 1 else ""
        if first in HEADER_LABELS and not label:  # a label in the first cell: same row
            first, label = "", first
        if first == "Frame":
            rows["axis"] = cells
            return meta, rows, k + 1, nl + 1
        if not first and label in HEADER_LABELS:
            rows[label] = cells
        elif not first and not label and "kind" not in rows:
            rows["kind"] = cells  # Rotation / Position / Mean Marker Error / Marker Quality
        else:
            raise AdapterError(path, f"Motive CSV: unexpected header row {k + 1} starting {line[:40]!r}")
    raise AdapterError(path, "Motive CSV: no 'Frame,Time' column-label row in the header")


def _groups(rows: dict[str, list[str]], n_cols: int) -> dict[tuple[str, str, str], dict[str, int]]:
    """(type, name, kind) -> {axis letter: column index}, in column order."""

    def cells(key: str) -> list[str]:
        r = [c.strip() for c in rows.get(key, [])]
        return r + [""] * (n_cols - len(r))

    t, n, k, a = cells("Type"), cells("Name"), cells("kind"), cells("axis")
    out: dict[tuple[str, str, str], dict[str, int]] = {}
    for j in range(2, n_cols):
        out.setdefault((t[j], n[j], k[j]), {})[a[j].upper()] = j
    return out


def _asset_and_part(name: str) -> tuple[str, str]:
    """ "Skel:LUArm" -> ("Skel", "luarm"); Motive 2 wrote "Skel_LUArm"."""
    sep = ":" if ":" in name else "_"
    a, _, b = name.rpartition(sep)
    return a, b.strip().lower()


def _bone_target(asset: str, part: str, parent: str) -> str | None:
    if part in BONES:
        return BONES[part]
    if parent.lower() == "root" or part == asset.lower():
        return "Hips"  # the root bone may carry the skeleton's name ("763:763")
    return None


def _cols(cols: dict[str, int], axes: str) -> list[int] | None:
    return [cols[a] for a in axes] if all(a in cols for a in axes) else None


def read_motive(
    path: Path, unit: str | None = None, up: str | None = None, src: Source | None = None
) -> tuple[list[dict], dict]:
    """Parse a Motive CSV (or `src`, its bytes as read once): tracks [{name, kind, points (m, Y up),
    up, unit_scale}], times, fps, info."""
    text = (src or read_source(path, limit=MAX_BYTES)).text()
    if not text.startswith("Format Version"):
        raise AdapterError(path, "Motive CSV: first cell is not 'Format Version'")
    meta, rows, start, data_at = _split_header(path, text)
    if not {"Type", "Name", "kind"} <= set(rows):
        raise AdapterError(path, "Motive CSV: header lacks the Type / Name / Rotation-Position rows")
    space = meta.get("Coordinate Space", "Global")
    if space.lower() != "global":
        raise AdapterError(path, f"Motive CSV: Coordinate Space {space!r}; only Global exports carry world positions")
    n_cols = len(rows["axis"])
    # cheap first: a line too long (or with too many cells) for the header's columns is refused
    # before numpy parses it (a 200 MB row took 3.7 GB to be refused by the column count)
    csv_text.check_data_lines(path, text, data_at, len(text), n_cols, start + 1)
    data = csv_text.numeric_block(path, text, start + 1, start=min(data_at, len(text)))
    if data.shape[1] < n_cols:  # rows may stop at their last value: pad the missing cells
        data = np.pad(data, ((0, 0), (0, n_cols - data.shape[1])), constant_values=np.nan)
    elif data.shape[1] > n_cols:
        raise AdapterError(path, f"data rows have {data.shape[1]} columns, the header names {n_cols}")
    try:
        fps = float(meta.get("Export Frame Rate") or meta.get("Capture Frame Rate") or "nan")
    except ValueError:
        fps = float("nan")
    times, fps = ms.frame_times(path, len(data), fps if np.isfinite(fps) else None, data[:, 1])
    groups = _groups(rows, n_cols)
    rot_type = meta.get("Rotation Type", "Quaternion")
    scale = (
        ms.unit_scale(path, unit)
        if unit
        else (ms.unit_scale(path, meta["Length Units"]) if meta.get("Length Units") else None)
    )
    tracks, reasons = _skeleton_tracks(groups, data, rot_type, rows)
    if not tracks:
        tracks, more = _rigid_body_tracks(groups, data)
        reasons += more
    if not tracks:
        tracks, more = _marker_tracks(path, groups, data, scale)
        reasons += more
    if not tracks:
        raise AdapterError(path, "Motive CSV: no body to convert: " + "; ".join(reasons))
    out = []
    for tr in tracks:
        s = tr.get("unit_scale") or scale or LENGTH_UNITS[detect_unit(_leg(tr["points"]))]
        pts = {k: v * (1.0 if tr.get("unit_scale") else s) for k, v in tr["points"].items()}
        pts, axis = ms.orient(path, pts, up, "y")  # Motive's default frame is Y up
        R = ms.up_rotation(axis)
        for point, (joint, vec) in tr.get("dirs", {}).items():
            pts[point] = pts[joint] + 0.1 * vec @ R.T  # 10 cm off the joint: only the direction counts
        ms.check_points(path, pts)
        out.append({**tr, "points": pts, "up": axis, "unit_scale": s})
    info = {
        "format_version": meta.get("Format Version"),
        "rotation_type": rot_type,
        "length_units": meta.get("Length Units"),
        "take_name": meta.get("Take Name"),
        "total_exported_frames": meta.get("Total Exported Frames"),
    }
    return out, {**info, "times": times, "fps": fps}


def _leg(pts: dict[str, np.ndarray]) -> float:
    v = np.linalg.norm(pts["LeftLeg"] - pts["LeftUpLeg"], axis=1) + np.linalg.norm(
        pts["LeftFoot"] - pts["LeftLeg"], axis=1
    )
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size and np.median(v) > 0 else 1.0


# Directions carried by bone orientations (rest frame = world axes): the face (+Z of the head)
# and the backs of the hands (+Y of the hand in the palms-down T-pose).
_ORIENTED = {
    "HeadFront": ("Head", (0.0, 0.0, 1.0)),
    "LeftHandUp": ("LeftHand", (0.0, 1.0, 0.0)),
    "RightHandUp": ("RightHand", (0.0, 1.0, 0.0)),
}


def _directions(quats: dict[str, np.ndarray]) -> dict[str, tuple[str, np.ndarray]]:
    out = {}
    for point, (joint, local) in _ORIENTED.items():
        q = quats.get(joint)
        if q is None:
            continue
        ok = np.isfinite(q).all(axis=1) & (np.linalg.norm(np.nan_to_num(q), axis=1) > 0.5)
        vec = np.full((len(q), 3), np.nan)
        if ok.any():
            vec[ok] = Rotation.from_quat(q[ok]).apply(local)  # X, Y, Z, W: scalar last
        out[point] = (joint, vec)
    return out


def _skeleton_tracks(groups, data, rot_type: str, rows) -> tuple[list[dict], list[str]]:
    parents = {}
    if "Parent" in rows:
        for t, n, p in zip(rows["Type"], rows["Name"], rows["Parent"]):
            if t.strip() == "Bone":
                parents[n.strip()] = p.strip()
    skels: dict[str, dict] = {}
    for (typ, name, kind), cols in groups.items():
        if typ != "Bone":
            continue
        asset, part = _asset_and_part(name)
        target = _bone_target(asset, part, parents.get(name, ""))
        if target is None:
            continue
        s = skels.setdefault(asset, {"points": {}, "quats": {}, "bones": {}})
        if kind == "Position" and (c := _cols(cols, "XYZ")):
            s["points"][target] = data[:, c]
            s["bones"][target] = name
        elif kind == "Rotation" and rot_type.lower() == "quaternion" and (c := _cols(cols, "XYZW")):
            s["quats"][target] = data[:, c]
    if not skels:
        return [], ["no skeleton bones"]
    tracks, reasons = [], []
    for asset, s in skels.items():
        miss = [n for n in retarget.REQUIRED if n not in s["points"]]
        if miss:
            reasons.append(f"skeleton {asset!r} lacks bones for {', '.join(miss)}")
            continue
        tracks.append(
            {
                "name": asset,
                "kind": "skeleton",
                "points": s["points"],
                "bones": s["bones"],
                "dirs": _directions(s["quats"]),
            }
        )
    return tracks, reasons


def _rigid_body_tracks(groups, data) -> tuple[list[dict], list[str]]:
    bodies: dict[str, dict] = {}
    names = []
    for (typ, name, kind), cols in groups.items():
        if typ != "Rigid Body" or kind != "Position":
            continue
        names.append(name)
        asset, part = _asset_and_part(name)
        target = BONES.get(part) or BONES.get(name.strip().lower())
        if target and (c := _cols(cols, "XYZ")):
            bodies.setdefault(asset if part in BONES else "", {})[target] = data[:, c]
    if not names:
        return [], []
    tracks = [
        {"name": a or "rigid bodies", "kind": "rigid-body segments", "points": p}
        for a, p in bodies.items()
        if all(n in p for n in retarget.REQUIRED)
    ]
    if tracks:
        return tracks, []
    shown = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
    return [], [f"only rigid bodies ({len(names)}: {shown}), which are not named as the body's segments"]


def _marker_tracks(path, groups, data, scale: float | None) -> tuple[list[dict], list[str]]:
    labels, cols = [], []
    for (typ, name, kind), c in groups.items():
        if typ == "Marker" and kind == "Position" and (cc := _cols(c, "XYZ")):
            labels.append(name)
            cols.append(cc)
    if not labels:
        return [], ["no labelled markers"]
    try:
        found = ms.pig_takes_points(path, labels, data[:, np.array(cols)], scale or 0.001)
    except AdapterError as e:
        return [], [f"marker-only export: {e.reason}"]
    return [
        {"name": s or "markers", "kind": "plug-in-gait markers", "points": p, "unit_scale": scale or 0.001}
        for s, p in found
    ], []


def read_takes(path: str | Path, unit: str | None = None, up: str | None = None, **_: object) -> Iterator[Take]:
    """The adapter entry point: one Motive CSV -> one take per skeleton (or marker subject)."""
    path = Path(path)
    src = read_source(path, limit=MAX_BYTES)
    tracks, info = read_motive(path, unit=unit, up=up, src=src)
    sha = src.sha256
    del src
    times, fps = info.pop("times"), info.pop("fps")
    lab = labels_for(path)
    group = sha[:16] if len(tracks) > 1 else None
    for k, tr in enumerate(tracks):
        prov = provenance(
            "optitrack",
            path,
            sha,
            lab,
            {
                **info,
                "asset": tr["name"],
                "kind": tr["kind"],
                "up_axis": tr["up"],
                "unit_scale": tr["unit_scale"],
                "source_frames": len(times),
                **({"bones": tr["bones"]} if "bones" in tr else {}),
            },
            subject=lab["subject"] or tr["name"],
            track=k,
            group_id=group,
        )
        warnings = list(lab["warnings"])  # a sidecar that could not be used
        if tr["kind"] == "skeleton" and not tr.get("dirs"):
            warnings.append(
                f"{path}: no quaternion rotations ({info['rotation_type']}): head yaw and hand "
                "roll come from positions only"
            )
        yield Take(points=tr["points"], times=times, source_fps=fps, provenance=prov, warnings=warnings)


ADAPTER = register(
    Adapter(name="optitrack", extensions=(".csv",), read=read_takes, sniff=sniff, companions=label_files)
)
