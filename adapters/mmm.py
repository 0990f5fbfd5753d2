"""KIT Motion-Language / MMM motions (`*_mmm.xml`): hardened XML reader, reference-model forward
kinematics and body points for retargeting (the sample corpus's MMM 1.x writer, with its inverse
kinematics, is `animgan.pipeline.samples.mmm`).

Layouts read: MMM 1.x (`<MMM><Motion><JointOrder>` + `<MotionFrames><MotionFrame>`, as in KIT-ML)
and the Sensor-based MMM 2.x (`<Sensors><Sensor type="ModelPose">` + `<Sensor type="Kinematic">`).
Only the first `<Motion>` is read, as the reference loaders do.  The XML parser refuses any DTD,
entity declaration or external reference before expanding anything (defusedxml, plus a byte scan
for `<!DOCTYPE` so the guard holds even where defusedxml is not installed).

The body model is the MMM reference model (`mmm_model.json`, generated once from the Simox file
`mmm_reference_model.xml` by `build_model`; the adapter never reads the model XML at run time).

Conventions, as one-line rules (the measurements on KIT-ML motion 00001 that fixed them:
docs/research-log.md#mmm-conventions; the model's segment lengths: docs/formats.md#mmm-segment-lengths;
`tests/test_mmm.py` re-checks the main ones):

* Reference height: the model's mm values are for a body 1 m tall; offsets are scaled by Height / 1 m.
* Segment lengths: a prismatic `*segment_joint`'s offset is `translationdirection x limits hi`; where
  its `<Transform>` disagrees (BP, BT, BLN, LS) that value is kept only as `transform_offset_mm`.
* Root: RootPosition is the pelvis centre between the hip joints, in mm; RootRotation (roll, pitch,
  yaw) in radians composes as R = Rz(yaw) Ry(pitch) Rx(roll) (Simox rpy).
* Axes: MMM is +z up, forward +y, the left side at -x; canonical = (-x, z, y) of MMM, in metres.
* Joint angles are radians about the model's axes, chained in the order of the model's Child links
  (e.g. LSx -> LSz -> LSy); frame times are the Timestep values, source_fps = 1 / median(diff).
* Hands: at the zero pose the palms face the thighs, so the back of the hand, the `HandUp`
  direction handed to retargeting, is lateral (-x on the left).
"""

from __future__ import annotations

import json
import os
import re
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.adapters.base import (
    Adapter,
    AdapterError,
    Source,
    is_file,
    read_bytes_checked,
    read_head,
    read_source,
    register,
)
from animgan.core.files import sha256_file
from animgan.core.motion import Provenance, Take

try:  # the hardened parser; the byte scan in `parse_xml` refuses DTDs even without it
    from defusedxml import DefusedXmlException
    from defusedxml import ElementTree as _defused_et
except ImportError:  # pragma: no cover (defusedxml is pinned; see the report)
    _defused_et = None

    class DefusedXmlException(ValueError):  # type: ignore[no-redef]
        pass


MODEL_JSON = Path(__file__).with_name("mmm_model.json")
MAX_XML_BYTES = 512 * 1024**2  # an ElementTree of this costs several times as much memory
MAX_SIDECAR_BYTES = 4 * 1024**2
DEFAULT_HEIGHT_M = 1.75
SAMPLE_FPS = 100.0
SAMPLE_META_KEY = "animgan_sample"  # marks a `_meta.json` written by the sample writer (pipeline/samples/mmm.py)

# MMM (x, y, z) -> canonical (x, y, z): left -x -> +X, up +z -> +Y, forward +y -> +Z.
MMM_TO_CANONICAL = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])

# Body point -> the MMM node whose origin it is.
BODY_NODES: dict[str, str] = {
    "Hips": "root_joint",
    "Spine": "BPSegment_joint",
    "Chest": "BTSegment_joint",
    "Neck": "collarSegment_joint",
    "Head": "BUNsegment_joint",
    "HeadTop": "HeadSegment_joint",
}
for _s, _m in (("Left", "L"), ("Right", "R")):
    BODY_NODES.update(
        {
            f"{_s}Arm": f"{_m}Ssegment_joint",
            f"{_s}ForeArm": f"{_m}Esegment_joint",
            f"{_s}Hand": f"{_m}Wsegment_joint",
            f"{_s}HandEnd": f"{_s}HandSegment_joint",
            f"{_s}UpLeg": f"{_m}Hsegment_joint",
            f"{_s}Leg": f"{_m}Ksegment_joint",
            f"{_s}Foot": f"{_m}Asegment_joint",
            f"{_s}ToeBase": f"{_m}Fx_joint",
        }
    )
EYE_NODES = ("LeftEyeSegmentY_joint", "RightEyeSegmentY_joint")  # midpoint: HeadFront
SOLE_NODES = ("LeftFootHeight_joint", "RightFootHeight_joint")  # under the ankles
HAND_FRAME = {"Left": "LeftHandSegment_joint", "Right": "RightHandSegment_joint"}
HAND_BACK = {"Left": np.array([-1.0, 0.0, 0.0]), "Right": np.array([1.0, 0.0, 0.0])}  # MMM local
HAND_UP_M = 0.1


class MmmFormatError(ValueError):
    pass


# ------------------------------------------------------------------------------- XML, hardened
def parse_xml(path: str | os.PathLike, limit: int = MAX_XML_BYTES) -> ET.Element:
    """The root element of an XML file, refusing DTDs, entities and external references."""
    return parse_xml_bytes(read_bytes_checked(path, limit, " for XML"), path)


def parse_xml_bytes(
    data: bytes, path: str | os.PathLike = "<bytes>", scan: bool = True, use_defused: bool = True
) -> ET.Element:
    """Two independent guards (each can be switched off for its test): a byte scan refusing any
    DTD before parsing, and defusedxml refusing DTDs, entities and external references."""
    # UTF-16/32 would hide markup from the byte scan; MMM files are ASCII/UTF-8.
    if b"\x00" in data[:4096]:
        raise AdapterError(path, "XML refused: not ASCII/UTF-8 (NUL bytes; UTF-16/32 is not read)")
    if scan and (b"<!DOCTYPE" in data or b"<!ENTITY" in data):
        raise AdapterError(path, "XML refused: it declares a DTD or entities (never expanded or fetched)")
    try:
        if use_defused and _defused_et is not None:
            return _defused_et.fromstring(data, forbid_dtd=True, forbid_entities=True, forbid_external=True)
        return ET.fromstring(data)
    except DefusedXmlException as e:
        raise AdapterError(path, f"XML refused: {type(e).__name__} ({e})") from None
    except ET.ParseError as e:
        raise AdapterError(path, f"malformed XML (truncated?): {e}") from None


# ------------------------------------------------------------------------------ model facts
def _model_value(model_xml: Path, el: ET.Element | None, key: str, what: str) -> float:
    text = el.get(key) if el is not None else None
    if text is None:
        raise AdapterError(model_xml, f"{what}: no {key!r} value")
    return float(text)


def _floats(model_xml: Path, el: ET.Element | None, names: str, what: str) -> np.ndarray:
    return np.array([_model_value(model_xml, el, k, what) for k in names])


def _read_model_nodes(model_xml: Path) -> tuple[str | None, dict[str | None, dict]]:
    root = parse_xml(model_xml)
    if root.tag != "Robot":
        raise AdapterError(model_xml, "not a Simox robot file (no <Robot> root)")
    nodes: dict[str | None, dict] = {}
    for n in root.iter("RobotNode"):
        name = n.get("name")
        m = n.find("Transform/Matrix4x4")
        T = np.eye(4)
        if m is not None:
            if (m.get("units") or "mm") != "mm":
                raise AdapterError(model_xml, f"{name}: Transform units {m.get('units')!r}, expected mm")
            T = np.array(
                [
                    [
                        _model_value(model_xml, m.find(f"row{i}"), f"c{j}", f"{name}: Transform row{i}")
                        for j in range(1, 5)
                    ]
                    for i in range(1, 5)
                ]
            )
        j = n.find("Joint")
        info = {"T": T, "children": [c.get("name") for c in n.findall("Child")], "type": None}
        if j is not None:
            info["type"] = j.get("type")
            if info["type"] == "revolute":
                info["axis"] = _floats(model_xml, j.find("axis"), "xyz", f"{name}: axis")
            elif info["type"] == "prismatic":
                info["direction"] = _floats(
                    model_xml, j.find("translationdirection"), "xyz", f"{name}: translationdirection"
                )
                info["hi"] = _model_value(model_xml, j.find("limits"), "hi", f"{name}: limits")
        nodes[name] = info
    return root.get("RootNode"), nodes


def _rest_positions(nodes: list[dict]) -> dict[str, np.ndarray]:
    """World positions (mm, reference body) of the JSON nodes in the zero pose."""
    pos: dict[str, np.ndarray] = {}
    rot: dict[str, np.ndarray] = {}
    for n in nodes:
        R = np.array(n["rotation"])
        if n["parent"] is None:
            pos[n["name"]], rot[n["name"]] = np.zeros(3), R
        else:
            p = n["parent"]
            pos[n["name"]] = pos[p] + rot[p] @ np.array(n["offset_mm"])
            rot[n["name"]] = rot[p] @ R
    return pos


def build_model(model_xml: str | os.PathLike) -> dict:
    """The kinematic facts the adapter uses, from the Simox reference model (see module doc)."""
    model_xml = Path(model_xml)
    root_name, raw = _read_model_nodes(model_xml)
    parent = {c: p for p, d in raw.items() for c in d["children"]}
    wanted = set(BODY_NODES.values()) | set(EYE_NODES) | set(SOLE_NODES) | set(HAND_FRAME.values())
    missing = sorted(w for w in wanted if w not in raw)
    if missing:
        raise AdapterError(model_xml, f"reference model lacks nodes {', '.join(missing)}")
    keep: set[str] = set()
    for node in wanted:
        w: str | None = node
        while w is not None and w not in keep:
            keep.add(w)
            w = parent.get(w)
    if root_name is None or root_name not in keep:
        raise AdapterError(model_xml, f"body nodes do not hang from the root node {root_name!r}")
    out_nodes: list[dict] = []

    def visit(name: str) -> None:
        d = raw[name]
        off = d["T"][:3, 3].copy()
        entry: dict = {"name": name, "parent": parent.get(name) if name != root_name else None}
        if d["type"] == "prismatic":
            seg = d["direction"] * d["hi"]
            if np.linalg.norm(seg - off) > 1e-9:
                entry["transform_offset_mm"] = off.round(6).tolist()
            off = seg
        entry["offset_mm"] = [float(round(v, 6)) + 0.0 for v in off]
        entry["rotation"] = [[float(round(v, 9)) + 0.0 for v in row] for row in d["T"][:3, :3]]
        entry["axis"] = d["axis"].tolist() if d["type"] == "revolute" and name != root_name else None
        out_nodes.append(entry)
        for c in d["children"]:
            if c in keep:
                visit(c)

    visit(root_name)
    rest = _rest_positions(out_nodes)
    sole = 0.5 * (rest[SOLE_NODES[0]] + rest[SOLE_NODES[1]])
    ref_mm = float(rest[BODY_NODES["HeadTop"]][2] - sole[2])
    frac = {
        k: round(float((rest[BODY_NODES[k]][2] - sole[2]) / ref_mm), 4)
        for k in ("LeftUpLeg", "Neck", "Head", "LeftArm")
    }
    return {
        "about": "MMM reference-model kinematics used by animgan.adapters.mmm (generated by build_model)",
        "source_file": model_xml.name,
        "source_sha256": sha256_file(model_xml),
        "reference_height_m": round(ref_mm / 1000.0, 6),
        "height_fractions": frac,
        "segment_length_rule": "prismatic *segment_joint offset = translationdirection * limits hi",
        "frame": "+z up, +y forward, left at -x; offsets in mm for the reference height",
        "root": root_name,
        "nodes": out_nodes,
    }


def model_json_text(model: dict) -> str:
    """The JSON file's text: one line per node, so a diff shows which node changed."""
    head = {k: v for k, v in model.items() if k != "nodes"}
    lines = ["{"] + [f" {json.dumps(k)}: {json.dumps(v)}," for k, v in head.items()]
    lines.append(' "nodes": [')
    lines += [f"  {json.dumps(n)}," for n in model["nodes"]]
    lines[-1] = lines[-1].rstrip(",")
    lines += [" ]", "}"]
    return "\n".join(lines) + "\n"


def write_model_json(model_xml: str | os.PathLike, out: Path = MODEL_JSON) -> None:
    """Regenerate `mmm_model.json` (run once, by hand, when the reference model changes)."""
    out.write_text(model_json_text(build_model(model_xml)))


@dataclass(frozen=True)
class Model:
    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets_m: np.ndarray  # (N, 3) at a 1 m body
    rotations: np.ndarray  # (N, 3, 3) fixed local rotations
    axes: tuple[np.ndarray | None, ...]
    index: dict[str, int] = field(hash=False, compare=False)

    def dof_names(self) -> list[str]:
        return [n for n, a in zip(self.names, self.axes) if a is not None]


@lru_cache(maxsize=1)
def load_model(path: Path = MODEL_JSON) -> Model:
    data = json.loads(Path(path).read_text())
    names = tuple(n["name"] for n in data["nodes"])
    index = {n: i for i, n in enumerate(names)}
    parents = tuple(-1 if n["parent"] is None else index[n["parent"]] for n in data["nodes"])
    ref = float(data["reference_height_m"])
    offsets = np.array([n["offset_mm"] for n in data["nodes"]], dtype=np.float64) / 1000.0 / ref
    rots = np.array([n["rotation"] for n in data["nodes"]], dtype=np.float64)
    axes = tuple(None if n["axis"] is None else np.array(n["axis"], dtype=np.float64) for n in data["nodes"])
    offsets.setflags(write=False)
    rots.setflags(write=False)
    return Model(names, parents, offsets, rots, axes, index)


def root_matrix(rpy: np.ndarray) -> np.ndarray:
    """(F, 3) roll, pitch, yaw -> (F, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return Rotation.from_euler("ZYX", np.asarray(rpy)[:, ::-1]).as_matrix()


def forward_kinematics(
    model: Model, q: dict[str, np.ndarray], root_pos_m: np.ndarray, root_rpy: np.ndarray, height_m: float
) -> tuple[np.ndarray, list[np.ndarray]]:
    """World positions (F, N, 3) metres and rotations (N arrays of (F, 3, 3)) of the model's
    nodes, MMM axes.  `q` maps DOF names to (F,) angles; absent DOFs stay at zero.  Loops over
    nodes only; a node that neither turns nor carries a fixed rotation shares its parent's array."""
    F = len(root_pos_m)
    pos = np.empty((F, len(model.names), 3))
    rot: list[np.ndarray] = []
    eye = np.eye(3)
    for i, (p, ax) in enumerate(zip(model.parents, model.axes)):
        local = model.rotations[i]
        if p < 0:
            pos[:, i] = root_pos_m
            g = root_matrix(root_rpy) @ local
        else:
            off = model.offsets_m[i] * height_m
            pos[:, i] = pos[:, p] + rot[p] @ off if off.any() else pos[:, p]
            g = rot[p] if np.array_equal(local, eye) else rot[p] @ local
        if ax is not None:
            angle = q.get(model.names[i])
            if angle is not None:
                g = g @ axis_rotation(ax, angle)
        rot.append(g)
    return pos, rot


def axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations by `angle` (F,) about a fixed unit axis (Rodrigues)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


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


def read(path: str | os.PathLike) -> MmmMotion:
    return parse_source(read_source(path, MAX_XML_BYTES, " for XML"))


def parse_source(src: Source) -> MmmMotion:
    try:
        return parse_motion(parse_xml_bytes(src.data, src.path))
    except MmmFormatError as e:
        raise AdapterError(src.path, f"MMM: {e}") from None


# ----------------------------------------------------------------------------- body points
def body_points(m: MmmMotion, path, model: Model | None = None) -> tuple[dict[str, np.ndarray], list[str]]:
    """World positions (metres, Y up) of the body points, plus warnings."""
    model = model or load_model()
    notes: list[str] = []
    dofs = set(model.dof_names())
    unknown = [n for n in m.joint_names if n not in dofs]
    used = [n for n in m.joint_names if n in dofs]
    if not used:
        raise AdapterError(path, "MMM: none of the motion's joints is a body joint of the MMM reference model")
    if unknown:
        notes.append(f"{len(unknown)} joint(s) not in the body model ignored: {', '.join(unknown[:8])}")
    height = m.height_m
    if height is None:
        height = DEFAULT_HEIGHT_M
        notes.append(f"no ModelProcessorConfig Height: the reference model is scaled to {height} m")
    if np.abs(m.joint_positions).max() > 2 * np.pi:
        notes.append("joint angles beyond 2 pi: read as radians, but they look like degrees")
    q = {n: m.joint_positions[:, k] for k, n in enumerate(m.joint_names) if n in dofs}
    pos, rot = forward_kinematics(model, q, m.root_position_mm / 1000.0, m.root_rotation, height)
    C = MMM_TO_CANONICAL
    P = pos @ C.T
    pts = {name: P[:, model.index[node]] for name, node in BODY_NODES.items()}
    pts["HeadFront"] = 0.5 * (P[:, model.index[EYE_NODES[0]]] + P[:, model.index[EYE_NODES[1]]])
    for side, node in HAND_FRAME.items():
        back = rot[model.index[node]] @ HAND_BACK[side]
        pts[side + "HandUp"] = pts[side + "Hand"] + HAND_UP_M * (back @ C.T)
    return pts, notes


# ------------------------------------------------------------------------------- sidecars
def _stem(path: Path) -> str:
    name = path.name
    return name[: -len("_mmm.xml")] if name.lower().endswith("_mmm.xml") else path.stem


def _sidecar_json(path: Path, tags: list[str], what: str):
    if not is_file(path):
        return None
    if path.stat().st_size > MAX_SIDECAR_BYTES:
        tags.append(f"oversized-{what}-json")
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        tags.append(f"bad-{what}-json")
        return None


def sidecars(path: Path) -> dict:
    """Annotations (JSON list of strings) and metadata (JSON object) beside the motion."""
    stem = _stem(path)
    tags: list[str] = []
    text: list[str] = []
    ann = _sidecar_json(path.with_name(f"{stem}_annotations.json"), tags, "annotations")
    if ann is not None:
        if isinstance(ann, list) and all(isinstance(a, str) for a in ann):
            text = [a.strip() for a in ann if a.strip()]
        else:
            tags.append("bad-annotations-json")
    meta = _sidecar_json(path.with_name(f"{stem}_meta.json"), tags, "meta")
    if meta is not None and not isinstance(meta, dict):
        tags.append("bad-meta-json")
        meta = None
    return {"text": text, "label": text[0] if text else None, "kit_meta": meta, "tags": tags}


# ------------------------------------------------------------------------------- adapter
def read_takes(path: str | Path, **_: object) -> Iterator[Take]:
    """The adapter entry point: one MMM file -> one take (its first Motion)."""
    path = Path(path)
    src = read_source(path, MAX_XML_BYTES, " for XML")
    m, sha = parse_source(src), src.sha256
    del src
    pts, notes = body_points(m, path)
    side = sidecars(path)
    times = m.times - m.times[0]
    fps = 1.0 / float(np.median(np.diff(times))) if len(times) > 1 else SAMPLE_FPS
    sm = re.fullmatch(r"(?:subject_id_)?(.+)", m.name) if m.name else None
    meta = {
        "layout": m.layout,
        "motion_name": m.name,
        "model_file": m.model_file,
        "height_m": m.height_m,
        "mass_kg": m.mass_kg,
        "source_frames": len(times),
        "n_motions": m.n_motions,
        "time_offset_s": float(m.times[0]),
    }
    if side["kit_meta"] is not None:
        meta["kit_meta"] = side["kit_meta"]
    kit = re.fullmatch(r"\d{5}_mmm\.xml", path.name.lower()) is not None
    sample = isinstance(side["kit_meta"], dict) and side["kit_meta"].get(SAMPLE_META_KEY) is True
    dataset = "kit-ml" if kit else "animgan-sample" if sample else (path.parent.name or "mmm")
    style = side["kit_meta"].get("style") if sample else None
    prov = Provenance(
        source="mmm",
        dataset=dataset,
        source_path=str(path),
        source_sha256=sha,
        label=side["label"],
        style=style if isinstance(style, str) else None,
        subject=sm.group(1) if sm else None,
        text=side["text"],
        tags=side["tags"],
        meta=meta,
    )
    yield Take(points=pts, times=times, source_fps=fps, provenance=prov, warnings=m.warnings + notes)


def sniff(path: Path) -> bool:
    """`*_mmm.xml` always (so a broken one is reported); another `.xml` only if it is an MMM
    document (the reference model `<Robot>` and other XML are left alone)."""
    if path.name.lower().endswith("_mmm.xml"):
        return True
    head = read_head(path, 4096)
    head = re.sub(rb"<\?.*?\?>|<!--.*?-->", b"", head.removeprefix(b"\xef\xbb\xbf"), flags=re.S).lstrip()
    return head.startswith(b"<MMM") and head[4:5] in (b">", b" ", b"\t", b"\r", b"\n", b"/")


def sidecar_files(path: Path) -> list[Path]:
    """The annotations and metadata files `sidecars` reads, present or not."""
    stem = _stem(path)
    return [path.with_name(f"{stem}_annotations.json"), path.with_name(f"{stem}_meta.json")]


ADAPTER = register(
    Adapter(name="mmm", extensions=("_mmm.xml", ".xml"), read=read_takes, sniff=sniff, companions=sidecar_files)
)
