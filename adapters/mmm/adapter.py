"""The MMM adapter: body points of a parsed motion by the reference model's forward kinematics,
`read_takes` (one file -> one take, with its sidecars' labels), `sniff` and the registration."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator

import numpy as np

from animgan.adapters.base import Adapter, AdapterError, read_head, read_source, register
from animgan.adapters.mmm.model import BODY_NODES, EYE_NODES, HAND_FRAME, load_model
from animgan.adapters.mmm.sidecars import sidecar_files, sidecars
from animgan.adapters.mmm.source import parse_source
from animgan.core import limits
from animgan.core.motion import Provenance, Take
from animgan.formats.mmm_xml import MAX_XML_BYTES, MmmMotion
from animgan.ops.mmm_kinematics import Model, forward_kinematics

DEFAULT_HEIGHT_M = 1.75
SAMPLE_FPS = 100.0
SAMPLE_META_KEY = "animgan_sample"  # marks a `_meta.json` written by the sample writer (pipeline/samples/mmm.py)

# MMM (x, y, z) -> canonical (x, y, z): left -x -> +X, up +z -> +Y, forward +y -> +Z.
MMM_TO_CANONICAL = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])

HAND_BACK = {"Left": np.array([-1.0, 0.0, 0.0]), "Right": np.array([1.0, 0.0, 0.0])}  # MMM local
HAND_UP_M = 0.1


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


# ------------------------------------------------------------------------------- adapter
def read_takes(path: str | Path, **_: object) -> Iterator[Take]:
    """The adapter entry point: one MMM file -> one take (its first Motion)."""
    path = Path(path)
    src = read_source(path, MAX_XML_BYTES, " for XML")
    m, sha = parse_source(src), src.sha256
    del src
    why = limits.times_problem(m.times, "the Timestep values")
    if why:
        raise AdapterError(path, f"MMM: {why}")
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
    yield Take(points=pts, times=times, source_fps=fps, provenance=prov, warnings=m.warnings + notes + side["warnings"])


def sniff(path: Path) -> bool:
    """`*_mmm.xml` always (so a broken one is reported); another `.xml` only if it is an MMM
    document (the reference model `<Robot>` and other XML are left alone)."""
    if path.name.lower().endswith("_mmm.xml"):
        return True
    head = read_head(path, 4096)
    head = re.sub(rb"<\?.*?\?>|<!--.*?-->", b"", head.removeprefix(b"\xef\xbb\xbf"), flags=re.S).lstrip()
    return head.startswith(b"<MMM") and head[4:5] in (b">", b" ", b"\t", b"\r", b"\n", b"/")


ADAPTER = register(
    Adapter(name="mmm", extensions=("_mmm.xml", ".xml"), read=read_takes, sniff=sniff, companions=sidecar_files)
)
