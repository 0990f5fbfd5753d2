"""The sample corpus's Vicon files: virtual Plug-in Gait markers of a motion in a Z-up lab (mm),
written as a Nexus CSV (Trajectories, with a short gap) or, where ezc3d is installed, as a C3D
file with the subject's widths in PROCESSING, both read by `animgan.adapters.vicon`.

The markers are placed on the canonical body where `animgan.ops.plugin_gait`'s rules expect them
(`plugin_gait_markers`, for the virtual subject's widths `sample_measurements`), so the adapter
recovers the joints."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from animgan.adapters import markersets as ms
from animgan.core import skeleton as sk
from animgan.core.files import atomic_path, atomic_write_text
from animgan.ops import kinematics
from animgan.ops import plugin_gait as pg
from animgan.pipeline.samples.labels import write_labels

SAMPLE_TAKE = "_01"  # one motion per action, in each of the two formats
SUBJECT = "Sample"
PELVIC_DEPTH_M = 0.150  # the sample corpus's ASIS-to-PSIS distance


def plugin_gait_markers(points: dict[str, np.ndarray], g: np.ndarray, meas: pg.Measurements) -> dict[str, np.ndarray]:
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
    up_thorax = pg.unit(points["Neck"] - points["Chest"])
    biacromial = np.linalg.norm(points["LeftArm"] - points["RightArm"], axis=-1, keepdims=True)
    # head: a ring of four markers above the top of the neck
    spacing, width = 0.19, 0.15
    hf, hu, hl = axis("Head", (0, 0, 1)), axis("Head", (0, 1, 0)), axis("Head", (1, 0, 0))
    centre = points["Head"] + pg.HEAD_DROP * spacing * hu
    for name, sf, sl in (("LFHD", 1, 1), ("RFHD", 1, -1), ("LBHD", -1, 1), ("RBHD", -1, -1)):
        m[name] = centre + sf * spacing / 2 * hf + sl * width / 2 * hl
    for s, side, sgn in (("L", "Left", 1.0), ("R", "Right", -1.0)):
        # leg: KNE/ANK on the lateral flexion axis, wands lateral in the hip-knee-KNE plane
        thigh = pg.unit(points[side + "Leg"] - points[side + "UpLeg"])
        lat_t = pg.unit(pg.perp(sgn * axis(side + "UpLeg", (1, 0, 0)), thigh))
        dk = known_width(meas.knee_width, s, "knee") / 2 + r
        m[s + "KNE"] = points[side + "Leg"] + dk * lat_t
        m[s + "THI"] = 0.5 * (points[side + "UpLeg"] + points[side + "Leg"]) + (dk + 0.03) * lat_t
        shank = pg.unit(points[side + "Foot"] - points[side + "Leg"])
        lat_s = pg.unit(pg.perp(sgn * axis(side + "Leg", (1, 0, 0)), shank))
        da = known_width(meas.ankle_width, s, "ankle") / 2 + r
        m[s + "ANK"] = points[side + "Foot"] + da * lat_s
        m[s + "TIB"] = 0.5 * (points[side + "Leg"] + points[side + "Foot"]) + (da + 0.03) * lat_s
        m[s + "TOE"] = points[side + "ToeBase"]
        m[s + "HEE"] = points[side + "Foot"] + axis(side + "Foot", (0, -0.06, -0.06))
        # arm: SHO above the shoulder centre, ELB on the lateral epicondyle, wrist bar, FIN
        m[s + "SHO"] = points[side + "Arm"] + pg.SHOULDER_DROP * biacromial * up_thorax
        upper = pg.unit(points[side + "ForeArm"] - points[side + "Arm"])
        fore = pg.unit(points[side + "Hand"] - points[side + "ForeArm"])
        # ELB on the flexion axis: the bend plane's normal (lateral side) once the elbow bends
        # clearly; for a near-straight arm the humerus' rest +Y (the lateral epicondyle).
        bend = np.cross(upper, fore)
        sin_b = np.linalg.norm(bend, axis=-1, keepdims=True)
        w = np.clip((np.degrees(np.arcsin(np.clip(sin_b, 0, 1))) - 4.0) / 4.0, 0.0, 1.0)
        hum = pg.unit(pg.perp(axis(side + "Arm", (0, 1, 0)), upper))
        lat_e = pg.unit(pg.perp(w * (-sgn) * np.nan_to_num(pg.unit(bend)) + (1 - w) * hum, upper))
        de = known_width(meas.elbow_width, s, "elbow") / 2 + r
        m[s + "ELB"] = points[side + "ForeArm"] + de * lat_e
        m[s + "UPA"] = 0.5 * (points[side + "Arm"] + points[side + "ForeArm"]) + 0.05 * lat_e
        m[s + "FRM"] = 0.5 * (points[side + "ForeArm"] + points[side + "Hand"]) + axis(side + "ForeArm", (0, 0.04, 0))
        radial = axis(side + "Hand", (0, 0, 1))  # thumb forward, palms down
        m[s + "WRA"] = points[side + "Hand"] + 0.03 * radial
        m[s + "WRB"] = points[side + "Hand"] - 0.03 * radial
        m[s + "FIN"] = points[side + "Hand"] + axis(side + "Hand", (sgn * 0.08, 0, 0))
    return m


def sample_measurements() -> pg.Measurements:
    """The widths the sample corpus's virtual subject has (the default ratios x canonical lengths)."""
    L = np.linalg.norm(sk.OFFSETS, axis=1)
    idx = sk.INDEX
    k = pg.DEFAULT_WIDTH_RATIOS["Knee"] * L[idx["LeftLeg"]]
    a = pg.DEFAULT_WIDTH_RATIOS["Ankle"] * L[idx["LeftFoot"]]
    e = pg.DEFAULT_WIDTH_RATIOS["Elbow"] * L[idx["LeftForeArm"]]
    return pg.Measurements({"L": k, "R": k}, {"L": a, "R": a}, {"L": e, "R": e})


def sample_markers(motion, rate: float | None = None) -> tuple[list[str], np.ndarray, float]:
    """Virtual Plug-in Gait markers of a SampleMotion in a Z-up lab, mm: (labels, (T, n, 3), rate)."""
    p = motion.joint_positions()
    g = kinematics.global_rotations(motion.rotations)
    pts = {n: p[:, i] for i, n in enumerate(sk.JOINTS)}
    m = plugin_gait_markers(pts, g, sample_measurements())
    names = list(pg.REQUIRED_MARKERS) + [n for n in pg.OPTIONAL_MARKERS if n in m and n != "SACR"]
    to_lab = ms.up_rotation("z").T  # Y up -> Z up
    xyz = np.stack([m[n] for n in names], axis=1) @ to_lab.T * 1000.0
    return [f"{SUBJECT}:{n}" for n in names], xyz, float(motion.fps)


def format_nexus_csv(labels: list[str], xyz: np.ndarray, rate: float, gaps: bool = True) -> str:
    """A Nexus-style CSV with one Trajectories section (and a Devices section before it)."""
    T, n, _ = xyz.shape
    lines = ["Devices", f"{int(round(rate * 10))}", ",,Imported Analog:Channel1", "Frame,Sub Frame,V", ",,V"]
    lines += [f"{f + 1},{s},0.0" for f in range(min(T, 3)) for s in range(10)]
    lines += [
        "",
        "Trajectories" + "," * (3 * n + 1),
        f"{rate:g}" + "," * (3 * n + 1),
        ",," + ",".join(f"{lab},," for lab in labels),
        "Frame,Sub Frame," + ",".join("X,Y,Z" for _ in labels),
        ",," + ",".join("mm,mm,mm" for _ in labels),
    ]
    body = np.concatenate([np.arange(1, T + 1)[:, None], np.zeros((T, 1)), xyz.reshape(T, -1)], axis=1)
    out = io.StringIO()
    np.savetxt(out, body, fmt=["%d", "%d"] + ["%.4f"] * (3 * n), delimiter=",")
    rows = out.getvalue().splitlines()
    if gaps and T > 40:  # a short occlusion, written as empty cells the way Nexus does
        for f in range(20, 24):
            cells = rows[f].split(",")
            cells[2 + 3 * 5 : 2 + 3 * 6] = ["", "", ""]
            rows[f] = ",".join(cells)
    return "\n".join(lines + rows) + "\n"


def write_c3d(path: Path, labels: list[str], xyz: np.ndarray, rate: float, meas: pg.Measurements | None) -> None:
    """Write points (mm) with ezc3d; subject widths into PROCESSING like Nexus does."""
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c.add_parameter("POINT", "UNITS", ["mm"])
    pts = np.ones((4, len(labels), len(xyz)))
    pts[:3] = np.transpose(xyz, (2, 1, 0))
    c["data"]["points"] = pts
    if meas is not None:
        for s in "LR":
            for key, widths in (
                ("KneeWidth", meas.knee_width),
                ("AnkleWidth", meas.ankle_width),
                ("ElbowWidth", meas.elbow_width),
            ):
                w = widths[s]
                if w is not None:  # an unknown width is left out (read_c3d reads it back as None)
                    c.add_parameter("PROCESSING", f"{s}{key}", [w * 1000.0])
        c.add_parameter("PROCESSING", "MarkerDiameter", [meas.marker_diameter * 1000.0])
    with atomic_path(path, suffix=".c3d") as tmp:  # ezc3d wants the .c3d ending
        c.write(str(tmp))


def _have_ezc3d() -> bool:
    try:
        import ezc3d  # noqa: F401
    except ImportError:  # the corpus must not break without the C3D library
        return False
    return True


def write_sample(motion, folder: Path) -> list[Path]:
    """Sample-corpus writer: the second motion of each action as a Nexus CSV or a C3D file."""
    if not motion.name.endswith(SAMPLE_TAKE):
        return []
    labels, xyz, rate = sample_markers(motion)
    as_c3d = sum(map(ord, motion.label)) % 2 == 0 and _have_ezc3d()
    path = Path(folder) / f"{motion.name}_pig.{'c3d' if as_c3d else 'csv'}"
    if as_c3d:
        write_c3d(path, labels, xyz, rate, sample_measurements())
    else:
        atomic_write_text(path, format_nexus_csv(labels, xyz, rate))
    side = write_labels(path, motion, "plug-in-gait-c3d" if as_c3d else "plug-in-gait-nexus-csv")
    return [path, side]
