"""What the mocap CSV adapters share: units, the up axis, frame times, point checks, Plug-in Gait subjects.

Used by the Vicon (Nexus CSV, C3D), OptiTrack Motive and joint-CSV adapters.  The CSV text itself is
read by `animgan.adapters.csv_text`; the Plug-in Gait joint-centre rules are `animgan.ops.plugin_gait`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.adapters.base import AdapterError
from animgan.core import limits
from animgan.core.units import LENGTH_UNITS
from animgan.ops.plugin_gait import (
    OPTIONAL_MARKERS,
    REQUIRED_MARKERS,
    Measurements,
    describe_missing,
    missing_markers,
    plugin_gait_points,
    subjects,
)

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
MAX_COORD_M = 1.0e4  # a body point 10 km from the origin is corrupt data


def unit_scale(path, word: str | None) -> float:
    """Metres per file unit for a units word ("mm", "Millimeters", ...)."""
    key = (word or "").strip().lower()
    if key not in UNIT_WORDS:
        raise AdapterError(path, f"unknown length unit {word!r} (known: {', '.join(sorted(LENGTH_UNITS))})")
    return LENGTH_UNITS[UNIT_WORDS[key]]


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
    d = points["Head"] - feet
    seen = np.isfinite(d)
    if not seen.any(axis=0).all():  # nanmean would warn "Mean of empty slice" on the console
        raise ValueError("no frame has both the head and the feet")
    v = np.where(seen, d, 0.0).sum(axis=0) / seen.sum(axis=0)  # nanmean's own sum and count
    axis = int(np.argmax(np.abs(v)))
    return ("-" if v[axis] < 0 else "") + "xyz"[axis]


def to_canonical_frame(points: dict[str, np.ndarray], scale: float, up: str) -> dict[str, np.ndarray]:
    """File units and axes -> metres, Y up."""
    R = up_rotation(up) * scale
    return {k: v @ R.T for k, v in points.items()}


def check_points(path, points: dict[str, np.ndarray]) -> None:
    """Refuse absurd coordinates (corrupt numbers) and tracks with no observed frame."""
    for name, v in points.items():
        if np.nanmax(np.abs(v), initial=0.0) > MAX_COORD_M:
            raise AdapterError(path, f"{name} lies over {MAX_COORD_M:g} m from the origin (corrupt data or wrong unit)")
    req = ("Hips", "Head", "LeftFoot", "RightFoot")
    if not any(np.isfinite(points[n]).all(axis=1).any() for n in req if n in points):
        raise AdapterError(path, "no frame observes the body (all coordinates missing)")


def frame_times(path, n: int, fps: float | None, time_col: np.ndarray | None) -> tuple[np.ndarray, float]:
    """Frame times from a time column when it is usable, else from the rate; a rate given (a
    header's, a mapping's) or one the time column gives must be within the shared bounds
    (`core.limits`), so corrupt numbers are refused here instead of failing the resampling."""
    if fps and (why := limits.rate_problem(fps)):  # 0 or None: not given
        raise AdapterError(path, why)
    if (
        time_col is not None
        and len(time_col) == n
        and np.isfinite(time_col).all()
        and (n == 1 or np.all(np.diff(time_col) > 0))
    ):
        t = np.asarray(time_col, dtype=np.float64)
        why = limits.times_problem(t, "the time column")
        if why:
            raise AdapterError(path, why)
        rate = fps if fps else (float((n - 1) / (t[-1] - t[0])) if n > 1 else 0.0)
        if rate:
            return t - t[0], float(rate)
    if not fps:
        raise AdapterError(path, f"no usable frame rate ({fps!r}) and no usable time column")
    return np.arange(n) / float(fps), float(fps)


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
