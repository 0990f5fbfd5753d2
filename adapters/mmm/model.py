"""The MMM reference model: the body nodes the adapter uses, `build_model` from the Simox model
XML into `mmm_model.json` (beside this module), and `load_model` of that file as a kinematic tree."""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from functools import lru_cache
from pathlib import Path

import numpy as np

from animgan.adapters.base import AdapterError
from animgan.adapters.mmm.source import parse_xml
from animgan.core.files import atomic_write_text, sha256_file
from animgan.ops.mmm_kinematics import Model

MODEL_JSON = Path(__file__).with_name("mmm_model.json")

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
    """The kinematic facts the adapter uses, from the Simox reference model (see the package doc)."""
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
    atomic_write_text(out, model_json_text(build_model(model_xml)))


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
