"""Plug-in Gait joint centres from markers, as pure functions: the marker set and one cited rule per joint.

Plug-in Gait (Vicon's full-body marker set, after Davis et al. 1991, the "Newington" gait model)
puts markers on the skin; the joint centres the retargeting stage wants are estimated from them
with one small, cited rule per joint (see `plugin_gait_points`).

Subject measurements the rules need (knee, ankle and elbow widths, marker diameter) come from the
file when it has them (C3D PROCESSING parameters, as Nexus writes them) and are otherwise
estimated from segment lengths with adult proportions (`DEFAULT_WIDTH_RATIOS`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def unit(v: np.ndarray) -> np.ndarray:
    """Unit vectors along the last axis (NaN for a zero vector)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, np.nan)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1, keepdims=True)


def perp(v: np.ndarray, axis_unit: np.ndarray) -> np.ndarray:
    """The part of v perpendicular to the unit vector `axis_unit`."""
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
    u = unit(proximal - marker)
    D = np.linalg.norm(proximal - marker, axis=-1, keepdims=True)
    w = -unit(perp(plane_point - marker, u))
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
    n = unit(np.cross(s, w))
    gamma = np.sqrt(np.clip(1.0 - _dot(a0, a0), 0.0, None)) * (1.0 if left else -1.0)
    a = unit(a0 + gamma * n)
    return marker - d * a


def harrington_hips(lasi: np.ndarray, rasi: np.ndarray, psis_mid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hip joint centres (left, right) by Harrington et al. 2007 (J Biomech 40:595-602), the
    equations from pelvic width PW (inter-ASIS) and depth PD (ASIS-mid to PSIS-mid), in mm in
    the ISB pelvis frame (origin ASIS midpoint; x anterior, y superior, z right):
        x = -0.24 PD - 9.9,  y = -0.30 PW - 10.9,  z = +-(0.33 PW + 7.3)."""
    origin = 0.5 * (lasi + rasi)
    z = unit(rasi - lasi)
    x = unit(perp(origin - psis_mid, z))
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
    up_thorax = unit(p["Neck"] - p["Chest"])
    biacromial = np.linalg.norm(m["LSHO"] - m["RSHO"], axis=-1, keepdims=True)
    front = 0.5 * (m["LFHD"] + m["RFHD"])
    back = 0.5 * (m["LBHD"] + m["RBHD"])
    centre = 0.5 * (front + back)
    fwd = front - back
    lat = 0.5 * (m["LFHD"] + m["LBHD"]) - 0.5 * (m["RFHD"] + m["RBHD"])
    up_head = unit(np.cross(fwd, lat))
    spacing = np.linalg.norm(fwd, axis=-1, keepdims=True)
    p["Head"] = centre - HEAD_DROP * spacing * up_head
    p["HeadTop"] = centre + 0.1 * up_head
    p["HeadFront"] = centre + 0.1 * unit(fwd)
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
            p[side + "HandUp"] = wjc + 0.1 * unit(sgn * np.cross(radial, m[s + "FIN"] - wjc))
    return p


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
