"""KIT MMM motion files (`*_mmm.xml`) as plain records: the hardened XML reader and the parse of a
motion document into an `MmmMotion`.  No adapter logic here (the reference model, forward
kinematics, sidecars and takes are `animgan.adapters.mmm`'s; the model's maths is
`animgan.ops.mmm_kinematics`).

Layouts read: MMM 1.x (`<MMM><Motion><JointOrder>` + `<MotionFrames><MotionFrame>`, as in KIT-ML)
and the Sensor-based MMM 2.x (`<Sensors><Sensor type="ModelPose">` + `<Sensor type="Kinematic">`).
Only the first `<Motion>` is read, as the reference loaders do.  The XML parser refuses any DTD,
entity declaration or external reference before expanding anything (defusedxml, plus a byte scan
for `<!DOCTYPE` so the guard holds even where defusedxml is not installed).
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from animgan.core import limits

try:  # the hardened parser; the byte scan in `parse_xml_bytes` refuses DTDs even without it
    from defusedxml import DefusedXmlException
    from defusedxml import ElementTree as _defused_et
except ImportError:  # pragma: no cover (defusedxml is pinned; see the report)
    _defused_et = None

    class DefusedXmlException(ValueError):  # type: ignore[no-redef]
        pass


MAX_XML_BYTES = 512 * 1024**2  # an ElementTree of this costs several times as much memory


class MmmFormatError(ValueError):
    pass


class MmmXmlError(MmmFormatError):
    """XML refused (a DTD, entities, not ASCII/UTF-8) or malformed; the message is the reason."""


# ------------------------------------------------------------------------------- XML, hardened
def parse_xml_bytes(data: bytes, scan: bool = True, use_defused: bool = True) -> ET.Element:
    """Two independent guards (each can be switched off for its test): a byte scan refusing any
    DTD before parsing, and defusedxml refusing DTDs, entities and external references."""
    # UTF-16/32 would hide markup from the byte scan; MMM files are ASCII/UTF-8.
    if b"\x00" in data[:4096]:
        raise MmmXmlError("XML refused: not ASCII/UTF-8 (NUL bytes; UTF-16/32 is not read)")
    if scan and (b"<!DOCTYPE" in data or b"<!ENTITY" in data):
        raise MmmXmlError("XML refused: it declares a DTD or entities (never expanded or fetched)")
    try:
        if use_defused and _defused_et is not None:
            return _defused_et.fromstring(data, forbid_dtd=True, forbid_entities=True, forbid_external=True)
        return ET.fromstring(data)
    except DefusedXmlException as e:
        raise MmmXmlError(f"XML refused: {type(e).__name__} ({e})") from None
    except ET.ParseError as e:
        raise MmmXmlError(f"malformed XML (truncated?): {e}") from None


# ------------------------------------------------------------------------------ motion parse
@dataclass
class MmmMotion:
    name: str
    layout: str  # "1.x" or "2.x"
    model_file: str | None
    height_m: float | None
    mass_kg: float | None
    joint_names: list[str]
    times: np.ndarray  # (F,)
    root_position_mm: np.ndarray  # (F, 3)
    root_rotation: np.ndarray  # (F, 3) roll, pitch, yaw (radians)
    joint_positions: np.ndarray  # (F, J) radians
    n_motions: int = 1
    warnings: list[str] = field(default_factory=list)


def _numbers(texts: Sequence[str | None], width: int, what: str) -> np.ndarray:
    """Texts of one element per frame -> (F, width) floats, parsed in one numpy call; the count
    of every frame is checked (by whitespace tokens) and every value must be finite."""
    if any(t is None for t in texts):
        k = next(i for i, t in enumerate(texts) if t is None)
        raise MmmFormatError(f"frame {k}: empty <{what}>")
    lines = [t for t in texts if t is not None]  # every text (none is None: checked above)
    counts = np.fromiter(map(len, map(str.split, lines)), dtype=np.int64, count=len(lines))
    bad = np.flatnonzero(counts != width)
    if bad.size:
        k = int(bad[0])
        raise MmmFormatError(f"frame {k}: <{what}> has {counts[k]} values, expected {width}")
    joined = " ".join(lines)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # older numpy: partial parse, caught below
            values = np.fromstring(joined, sep=" ") if joined.strip() else np.zeros(0)
    except ValueError:  # numpy >= 2.3 raises on a token that is not a number
        values = np.zeros(0)
    if values.size != counts.sum():
        for k, t in enumerate(lines):  # error path only: name the frame
            try:
                np.array(t.split(), dtype=np.float64)
            except ValueError:
                raise MmmFormatError(f"frame {k}: non-numeric value in <{what}>") from None
        raise MmmFormatError(f"non-numeric value in <{what}>")
    out = values.reshape(len(lines), width)
    if not np.isfinite(out).all():
        k = int(np.argwhere(~np.isfinite(out))[0, 0])
        raise MmmFormatError(f"frame {k}: non-finite value (NaN or infinity) in <{what}>")
    return out


def _float_text(el: ET.Element | None) -> float | None:
    if el is None or el.text is None or not el.text.strip():
        return None
    try:
        v = float(el.text)
    except ValueError:
        raise MmmFormatError(f"<{el.tag}> is not a number: {el.text.strip()[:40]!r}") from None
    if not np.isfinite(v):
        raise MmmFormatError(f"<{el.tag}> is not finite")
    return v


def _model_info(motion: ET.Element) -> tuple[str | None, float | None, float | None]:
    model = motion.find("Model")
    model_file = None
    if model is not None:
        model_file = model.get("path") or (model.findtext("File") or "").strip() or None
    cfg = motion.find("ModelProcessorConfig")
    if cfg is None and model is not None:  # MMM 2.x keeps it inside <Model>
        cfg = model.find("ModelProcessorConfig")
    height = _float_text(cfg.find("Height")) if cfg is not None else None
    mass = _float_text(cfg.find("Mass")) if cfg is not None else None
    if height is not None and not 0.3 < height < 3.0:
        raise MmmFormatError(f"Height {height} m is not a human height")
    return model_file, height, mass


def _unique_names(names: Sequence[str | None], where: str) -> list[str]:
    if not names:
        raise MmmFormatError(f"{where} lists no joints")
    if any(not n for n in names):
        raise MmmFormatError(f"{where} has a joint without a name")
    named = [n for n in names if n]  # every name (none is empty: checked above)
    if len(set(named)) != len(named):
        dup = sorted({n for n in named if named.count(n) > 1})
        raise MmmFormatError(f"{where} repeats joints: {', '.join(dup)}")
    return named


def _parse_v1(motion: ET.Element) -> dict:
    order = motion.find("JointOrder")
    if order is None:
        raise MmmFormatError("no <JointOrder> in the Motion")
    names = _unique_names([j.get("name") for j in order.findall("Joint")], "<JointOrder>")
    frames_el = motion.find("MotionFrames")
    if frames_el is None:
        raise MmmFormatError("no <MotionFrames> in the Motion")
    frames = frames_el.findall("MotionFrame")
    if not frames:
        raise MmmFormatError("<MotionFrames> holds no <MotionFrame>")
    cols = {}
    for tag in ("Timestep", "RootPosition", "RootRotation", "JointPosition"):
        texts = [e.text for e in frames_el.iter(tag)]
        if len(texts) != len(frames):
            k = next((i for i, f in enumerate(frames) if f.find(tag) is None), len(frames) - 1)
            raise MmmFormatError(f"frame {k}: no <{tag}> ({len(texts)} for {len(frames)} frames)")
        cols[tag] = texts
    return {
        "names": names,
        "times": _numbers(cols["Timestep"], 1, "Timestep")[:, 0],
        "root_pos": _numbers(cols["RootPosition"], 3, "RootPosition"),
        "root_rot": _numbers(cols["RootRotation"], 3, "RootRotation"),
        "q": _numbers(cols["JointPosition"], len(names), "JointPosition"),
    }


def _measurements(sensor: ET.Element, what: str) -> tuple[list[ET.Element], np.ndarray]:
    ms = sensor.findall("Measurements/Measurement") or sensor.findall("Measurement")
    if not ms:
        raise MmmFormatError(f"{what} sensor has no <Measurement>")
    stamps = [m.get("timestep") for m in ms]
    if any(s is None for s in stamps):
        raise MmmFormatError(f"{what} measurement {stamps.index(None)} has no timestep attribute")
    return ms, _numbers(stamps, 1, f"{what} timestep")[:, 0]


def _parse_v2(motion: ET.Element) -> dict:
    sensors = motion.find("Sensors")
    if sensors is None:  # parse_motion reads the 2.x layout only where there is one
        raise MmmFormatError("no <Sensors> in the Motion")
    pose = [s for s in sensors if s.get("type") == "ModelPose"]
    kin = [s for s in sensors if s.get("type") == "Kinematic"]
    if not pose:
        raise MmmFormatError("MMM 2.x motion without a ModelPose sensor (root trajectory)")
    if not kin:
        raise MmmFormatError("MMM 2.x motion without a Kinematic sensor (no JointOrder/joints)")
    ms, times = _measurements(pose[0], "ModelPose")
    cols = {}
    for tag in ("RootPosition", "RootRotation"):
        texts = [m.findtext(tag) for m in ms]
        cols[tag] = _numbers(texts, 3, tag)
    names: list[str] = []
    qcols: list[np.ndarray] = []
    for s in kin:
        cfg = s.find("Configuration")
        jn = _unique_names(
            [j.get("name") for j in (cfg.findall("Joint") if cfg is not None else [])],
            "Kinematic sensor <Configuration>",
        )
        kms, kt = _measurements(s, "Kinematic")
        q = _numbers([m.findtext("JointPosition") for m in kms], len(jn), "JointPosition")
        if len(kt) != len(times) or not np.allclose(kt, times, atol=1e-6):
            # Not synchronised with the root: interpolate onto the ModelPose times.
            if len(kt) < 2 or not np.all(np.diff(kt) > 0):
                raise MmmFormatError("Kinematic sensor timesteps are not increasing")
            q = np.stack([np.interp(times, kt, q[:, c]) for c in range(q.shape[1])], axis=1)
        names += jn
        qcols.append(q)
    _unique_names(names, "Kinematic sensors")
    return {
        "names": names,
        "times": times,
        "root_pos": cols["RootPosition"],
        "root_rot": cols["RootRotation"],
        "q": np.concatenate(qcols, axis=1),
    }


def _check_magnitudes(d: dict) -> None:
    """Refuse a root position beyond limits.MAX_FILE_UNITS (millimetres) or an angle beyond
    limits.MAX_ROTATION_RAD: corrupt numbers, which the kinematics would read as a glitch of
    the motion (sine and cosine of 1e308) or overflow on."""
    for key, tag, bound, unit in (
        ("root_pos", "RootPosition", limits.MAX_FILE_UNITS, "mm"),
        ("root_rot", "RootRotation", limits.MAX_ROTATION_RAD, "rad"),
        ("q", "JointPosition", limits.MAX_ROTATION_RAD, "rad"),
    ):
        at = limits.first_over(d[key], bound)
        if at is not None:
            raise MmmFormatError(
                f"frame {at[0]}: <{tag}> value {d[key][at]:g} {unit} is beyond {bound:,.0f} {unit}: corrupt data"
            )


def parse_motion(root: ET.Element) -> MmmMotion:
    """The first <Motion> of a parsed MMM document (1.x or 2.x layout)."""
    if root.tag != "MMM":
        raise MmmFormatError(f"root element <{root.tag}>, expected <MMM> (an MMM motion file)")
    motions = root.findall("Motion")
    if not motions:
        raise MmmFormatError("no <Motion> element")
    motion = motions[0]
    model_file, height, mass = _model_info(motion)
    layout = "2.x" if motion.find("Sensors") is not None else "1.x"
    d = _parse_v2(motion) if layout == "2.x" else _parse_v1(motion)
    times = d["times"]
    if len(times) > 1 and not np.all(np.diff(times) > 0):
        k = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
        raise MmmFormatError(f"frame {k}: Timestep {times[k]:g} does not increase (previous {times[k - 1]:g})")
    _check_magnitudes(d)
    out = MmmMotion(
        name=motion.get("name") or "",
        layout=layout,
        model_file=model_file,
        height_m=height,
        mass_kg=mass,
        joint_names=d["names"],
        times=times,
        root_position_mm=d["root_pos"],
        root_rotation=d["root_rot"],
        joint_positions=d["q"],
        n_motions=len(motions),
    )
    if len(motions) > 1:
        out.warnings.append(f"{len(motions)} <Motion> elements: only the first ({out.name!r}) is read")
    return out
