"""The sample corpus's Vicon files: virtual Plug-in Gait markers of a motion in a Z-up lab (mm),
written as a Nexus CSV (Trajectories, with a short gap) or, where ezc3d is installed, as a C3D
file with the subject's widths in PROCESSING, both read by `animgan.adapters.vicon`."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from animgan.adapters import markersets as ms
from animgan.core import skeleton as sk
from animgan.core.files import atomic_path, atomic_write_text
from animgan.ops import kinematics
from animgan.pipeline.samples.labels import write_labels

SAMPLE_TAKE = "_01"  # one motion per action, in each of the two formats
SUBJECT = "Sample"


def sample_markers(motion, rate: float | None = None) -> tuple[list[str], np.ndarray, float]:
    """Virtual Plug-in Gait markers of a SampleMotion in a Z-up lab, mm: (labels, (T, n, 3), rate)."""
    p = motion.joint_positions()
    g = kinematics.global_rotations(motion.rotations)
    pts = {n: p[:, i] for i, n in enumerate(sk.JOINTS)}
    m = ms.plugin_gait_markers(pts, g, ms.sample_measurements())
    names = list(ms.REQUIRED_MARKERS) + [n for n in ms.OPTIONAL_MARKERS if n in m and n != "SACR"]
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


def write_c3d(path: Path, labels: list[str], xyz: np.ndarray, rate: float, meas: ms.Measurements | None) -> None:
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
        write_c3d(path, labels, xyz, rate, ms.sample_measurements())
    else:
        atomic_write_text(path, format_nexus_csv(labels, xyz, rate))
    side = write_labels(path, motion, "plug-in-gait-c3d" if as_c3d else "plug-in-gait-nexus-csv")
    return [path, side]
