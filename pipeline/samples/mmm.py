"""The sample corpus's MMM files: each motion at 100 Hz as an MMM 1.x document (KIT-ML layout)
on the reference model's 44 KIT-ML joints, from canonical rotations by inverse kinematics onto
the model of `animgan.adapters.mmm`, with the `_annotations.json` and `_meta.json` beside it."""

from __future__ import annotations

import io
import json
import warnings
from functools import lru_cache
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from animgan.adapters.mmm import (
    MMM_TO_CANONICAL,
    MODEL_JSON,
    SAMPLE_FPS,
    SAMPLE_META_KEY,
    Model,
    forward_kinematics,
    load_model,
)
from animgan.core import skeleton as sk
from animgan.core.files import atomic_write_text
from animgan.ops import kinematics

KIT_FOOT_DOFS = ("LMrot_joint", "LFx_joint", "RMrot_joint", "RFx_joint")  # with the IK groups: KIT-ML's 44

# Canonical joint -> (MMM node where its DOF group starts, MMM node at the bone's far end); the
# group's DOFs are the revolute nodes that follow the start node (used by the writer's IK).
IK_GROUPS: dict[str, tuple[str, str]] = {
    "Hips": ("root_joint", "BPSegment_joint"),
    "Spine": ("BPSegment_joint", "BTSegment_joint"),
    "Chest": ("BTSegment_joint", "collarSegment_joint"),
    "Neck": ("BLNsegment_joint", "BUNsegment_joint"),
    "Head": ("BUNsegment_joint", "HeadSegment_joint"),
}
for _s, _m in (("Left", "L"), ("Right", "R")):
    IK_GROUPS.update(
        {
            f"{_s}Arm": (f"{_m}Ssegment_joint", f"{_m}Esegment_joint"),
            f"{_s}ForeArm": (f"{_m}Esegment_joint", f"{_m}Wsegment_joint"),
            f"{_s}Hand": (f"{_m}Wsegment_joint", f"{_s}HandSegment_joint"),
            f"{_s}UpLeg": (f"{_m}Hsegment_joint", f"{_m}Ksegment_joint"),
            f"{_s}Leg": (f"{_m}Ksegment_joint", f"{_m}Asegment_joint"),
            f"{_s}Foot": (f"{_m}Asegment_joint", f"{_m}Fx_joint"),
        }
    )

_CANON_BONE_END = {"Hips": "Spine", "Spine": "Chest", "Chest": "Neck", "Neck": "Head", "Head": "HeadTop"}
for _s in ("Left", "Right"):
    _CANON_BONE_END.update(
        {
            f"{_s}Arm": f"{_s}ForeArm",
            f"{_s}ForeArm": f"{_s}Hand",
            f"{_s}Hand": f"{_s}HandEnd",
            f"{_s}UpLeg": f"{_s}Leg",
            f"{_s}Leg": f"{_s}Foot",
            f"{_s}Foot": f"{_s}ToeBase",
        }
    )


def _canonical_rest_dirs() -> dict[str, np.ndarray]:
    """Canonical rest direction of each IK bone (joint -> the body point at its far end)."""
    rest = sk.rest_positions()
    tips = {"HeadTop": "Head", "LeftHandEnd": "LeftHand", "RightHandEnd": "RightHand"}
    out = {}
    for j, end in _CANON_BONE_END.items():
        tip = rest[sk.INDEX[tips[end]]] + sk.END_SITES[sk.INDEX[tips[end]]] if end in tips else rest[sk.INDEX[end]]
        out[j] = tip - rest[sk.INDEX[j]]
    return out


@lru_cache(maxsize=1)
def ik_plan(model_path: Path = MODEL_JSON) -> dict:
    """Per canonical joint: its DOF chain (names, axis letters), the MMM start node and the fixed
    rotation A (MMM segment frame -> canonical rest frame) aligning the rest bone directions."""
    model = load_model(model_path)
    pos, _ = forward_kinematics(model, {}, np.zeros((1, 3)), np.zeros((1, 3)), 1.0)
    C = MMM_TO_CANONICAL
    canon = _canonical_rest_dirs()
    kids: dict[int, list[int]] = {}
    for i, p in enumerate(model.parents):
        kids.setdefault(p, []).append(i)
    plan = {}
    for j, (start, end) in IK_GROUPS.items():
        i = model.index[start]
        chain: list[str] = []
        if j != "Hips":
            k = i
            while True:  # the revolute nodes right after the start node, without a transform
                nxt = [
                    c
                    for c in kids.get(k, [])
                    if model.axes[c] is not None
                    and np.allclose(model.rotations[c], np.eye(3))
                    and not np.any(model.offsets_m[c])
                ]
                if len(nxt) != 1:
                    break
                k = nxt[0]
                chain.append(model.names[k])
        letters = ""
        for n in chain:
            ax = model.axes[model.index[n]]
            if ax is None or np.count_nonzero(ax) != 1 or ax.max() != 1.0:
                raise ValueError(f"{n}: IK needs a +x/+y/+z axis, not {ax}")
            letters += "XYZ"[int(np.argmax(ax))]
        d_m = C @ (pos[0, model.index[end]] - pos[0, i])
        d_c = canon[j]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # parallel vectors: identity is right
            align, _ = Rotation.align_vectors([d_c], [d_m])
        # MMM segment rotation (in MMM world) before the DOFs, at the zero pose
        plan[j] = {"dofs": chain, "letters": letters, "start": start, "A": align.as_matrix() @ C}
    return plan


def _resample(rotations: np.ndarray, root: np.ndarray, fps: float, new_fps: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(len(rotations)) / fps
    n = int(np.floor(t[-1] * new_fps + 1e-6)) + 1
    new_t = np.minimum(np.arange(n) / new_fps, t[-1])  # never past the last source frame
    q = np.empty((len(new_t), sk.N_JOINTS, 4))
    for j in range(sk.N_JOINTS):  # loop over joints, each one vectorised over frames
        r = Rotation.from_quat(rotations[:, j], scalar_first=True)
        q[:, j] = Slerp(t, r)(new_t).as_quat(scalar_first=True)
    p = np.stack([np.interp(new_t, t, root[:, c]) for c in range(3)], axis=1)
    return q, p


def canonical_to_mmm(
    rotations: np.ndarray, root_position: np.ndarray, model: Model | None = None
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Canonical local rotations + root (metres, Y up) -> the 44 KIT-ML joint angles by DOF
    name, root position (mm) and root rpy, for a body of the canonical height.

    Each canonical joint's world rotation, carried to the MMM segment frame by the fixed rest
    alignment A, gives the MMM segment's world rotation; its rotation relative to the parent
    segment is decomposed into the segment's DOF axes in chain order (scipy Euler).  Missing
    axes (elbow, wrist: 2 DOF; knee: 1) drop their share of the rotation."""
    model = model or load_model()
    plan = ik_plan()
    G = kinematics.global_rotations(rotations)  # (F, 21, 3, 3) canonical world
    C = MMM_TO_CANONICAL
    F = len(G)
    world = {j: C.T @ G[:, sk.INDEX[j]] @ p["A"] for j, p in plan.items()}  # MMM world
    angles: dict[str, np.ndarray] = {}
    rpy = Rotation.from_matrix(world["Hips"]).as_euler("ZYX")[:, ::-1]
    parent_of = {"Spine": "Hips", "Chest": "Spine", "Neck": "Chest", "Head": "Neck"}
    for side in ("Left", "Right"):
        parent_of.update(
            {
                side + "Arm": "Chest",
                side + "ForeArm": side + "Arm",
                side + "Hand": side + "ForeArm",
                side + "UpLeg": "Hips",
                side + "Leg": side + "UpLeg",
                side + "Foot": side + "Leg",
            }
        )
    # The fixed rotations between a parent group's frame and the child's start node.
    _, rest_rot = forward_kinematics(model, {}, np.zeros((1, 3)), np.zeros((1, 3)), 1.0)
    for j, par in parent_of.items():
        p = plan[j]
        last = model.index[plan[par]["dofs"][-1] if plan[par]["dofs"] else plan[par]["start"]]
        before = world[par] @ (rest_rot[last][0].T @ rest_rot[model.index[p["start"]]][0])
        local = np.swapaxes(before, -1, -2) @ world[j]
        letters = p["letters"]
        order = letters + "".join(a for a in "XYZ" if a not in letters)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # gimbal lock: still a valid decomposition
            e = Rotation.from_matrix(local).as_euler(order)
        for k, n in enumerate(p["dofs"]):
            angles[n] = e[:, k]
    root_mm = (np.asarray(root_position, dtype=np.float64) @ C) * 1000.0  # canonical -> MMM
    for n in KIT_FOOT_DOFS:  # the metatarsal and toe joints are not driven: zero
        angles.setdefault(n, np.zeros(F))
    return angles, root_mm, rpy


def format_mmm(
    name: str,
    times: np.ndarray,
    root_mm: np.ndarray,
    rpy: np.ndarray,
    angles: dict[str, np.ndarray],
    height_m: float,
    mass_kg: float = 70.0,
) -> str:
    """An MMM 1.x document (KIT-ML layout)."""
    names = sorted(angles)
    q = np.stack([angles[n] for n in names], axis=1)

    def rows(a: np.ndarray, fmt: str) -> list[str]:
        buf = io.StringIO()
        np.savetxt(buf, a, fmt=fmt, delimiter=" ")
        return buf.getvalue().splitlines()

    ts, rp, rr, jp = rows(times[:, None], "%.4f"), rows(root_mm, "%.4f"), rows(rpy, "%.7f"), rows(q, "%.7f")
    out = io.StringIO()
    out.write("<?xml version='1.0'?>\n<MMM>\n")
    out.write(f"\t<Motion name={quoteattr(name)}>\n\t\t<Model>\n\t\t\t<File>mmm.xml</File>\n\t\t</Model>\n")
    out.write(
        f"\t\t<ModelProcessorConfig type='Winter'>\n\t\t\t<Height>{height_m:g}</Height>\n"
        f"\t\t\t<Mass>{mass_kg:g}</Mass>\n\t\t</ModelProcessorConfig>\n\t\t<JointOrder>\n"
    )
    out.writelines(f"\t\t\t<Joint name={quoteattr(n)}/>\n" for n in names)
    out.write("\t\t</JointOrder>\n\t\t<MotionFrames>\n")
    out.writelines(
        f"\t\t\t<MotionFrame>\n\t\t\t\t<Timestep>{a}</Timestep>\n\t\t\t\t<RootPosition>{b}</RootPosition>\n"
        f"\t\t\t\t<RootRotation>{c}</RootRotation>\n\t\t\t\t<JointPosition>{d}</JointPosition>\n"
        "\t\t\t</MotionFrame>\n"
        for a, b, c, d in zip(ts, rp, rr, jp)
    )
    out.write("\t\t</MotionFrames>\n\t</Motion>\n</MMM>\n")
    return out.getvalue()


def write_sample(motion, folder: Path) -> list[Path]:
    """Sample-corpus writer: the motion at 100 Hz as an MMM 1.x file on the reference model's
    44 KIT-ML joints, plus `<name>_annotations.json` holding its label."""
    folder = Path(folder)
    rot, root = _resample(
        np.asarray(motion.rotations, dtype=np.float64),
        np.asarray(motion.root_position, dtype=np.float64),
        motion.fps,
        SAMPLE_FPS,
    )
    angles, root_mm, rpy = canonical_to_mmm(rot, root)
    times = np.arange(len(rot)) / SAMPLE_FPS
    path = folder / f"{motion.name}_mmm.xml"
    atomic_write_text(path, format_mmm(f"subject_id_{motion.subject}", times, root_mm, rpy, angles, sk.HEIGHT_M))
    ann = folder / f"{motion.name}_annotations.json"
    atomic_write_text(ann, json.dumps([motion.label]))
    meta = folder / f"{motion.name}_meta.json"
    atomic_write_text(meta, json.dumps({SAMPLE_META_KEY: True, "style": motion.style}))
    return [path, ann, meta]
