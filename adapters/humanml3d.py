"""HumanML3D joint positions: `new_joints/<id>.npy`, T x 22 x 3 float world positions (metres,
Y up, 20 fps) of the SMPL body joints, as HumanML3D's motion_representation step writes them:

    pelvis, left hip, right hip, spine1, left knee, right knee, spine2, left ankle, right ankle,
    spine3, left foot, right foot, neck, left collar, right collar, head, left shoulder,
    right shoulder, left elbow, right elbow, left wrist, right wrist

Beside the folder (HumanML3D's layout):
- `texts/<id>.txt`: captions, one per line as `caption#tokens#start#end` (start/end in seconds,
  0 and 0 for the whole motion) -> `text`, with each caption's interval in `meta_json`;
- `train.txt`, `val.txt`, `test.txt`: the official split lists (one id a line) -> the split
  under `--split-by official`.  `M<id>` is HumanML3D's mirrored copy of `<id>`: one take.
A `<id>.labels.json` sidecar (animgan's own: dataset, label, style, subject, take) may add labels.

Read with `allow_pickle=False`: an object array is refused, never unpickled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from animgan.adapters import smpl_body
from animgan.adapters.base import Adapter, AdapterError, is_file, npy_header, read_labels_sidecar, register
from animgan.core import limits
from animgan.core.files import sha256_file
from animgan.core.motion import Provenance, Take
from animgan.ops.retarget import CHEST_FRACTION, SPINE_FRACTION, along_chain

FPS = 20.0
# HumanML3D's 22 joints are SMPL's body joints, in SMPL's order, read onto the body points the
# same way (SMPL's "foot" is the ball of the foot; its collar the sternal end of the clavicle;
# Spine and Chest along pelvis-spine1-2-3-neck)
JOINTS = smpl_body.JOINTS[: smpl_body.BODY_JOINTS]
J = {n: i for i, n in enumerate(JOINTS)}
POINT_JOINTS = {bp: j for bp, j in smpl_body.POINT_JOINTS.items() if j in J}
SPINE_CHAIN = smpl_body.SPINE_CHAIN
SPLIT_FILES = {"train": "train.txt", "val": "val.txt", "test": "test.txt"}
MAX_FRAMES = 1_000_000  # 14 hours at 20 fps: a header beyond it is not a motion
MAX_TEXT_BYTES = 1 << 20
MAX_LIST_BYTES = 64 << 20


def _header(path: Path) -> tuple[np.dtype, tuple[int, ...]] | None:
    """The .npy header (dtype, shape), read without loading or unpickling; None if not an .npy."""
    try:
        with open(path, "rb") as f:
            return npy_header(f)
    except OSError:
        return None


def sniff(path: Path) -> bool:
    """An .npy of floats shaped (T, 22, 3): other .npy files (NTU's pickled dicts, HumanML3D's
    263-wide feature vectors) are not this adapter's."""
    h = _header(path)
    return h is not None and h[0].kind == "f" and len(h[1]) == 3 and h[1][1:] == (22, 3)


def dataset_root(path: Path) -> Path:
    """The HumanML3D folder: the parent of `new_joints/`, else the file's own folder."""
    return path.parent.parent if path.parent.name == "new_joints" else path.parent


def take_id(path: Path) -> str:
    """The motion's id, its mirrored copy (`M<id>`) folded onto the original."""
    stem = path.stem
    return stem[1:] if stem.startswith("M") and stem[1:].isdigit() else stem


def captions(path: Path) -> tuple[list[dict], list[str]]:
    """([{"text", "tokens", "start", "end"}], warnings) from texts/<id>.txt."""
    f = dataset_root(path) / "texts" / f"{path.stem}.txt"
    if not is_file(f):
        return [], []
    if f.stat().st_size > MAX_TEXT_BYTES:
        return [], [f"{f}: over {MAX_TEXT_BYTES} bytes, captions not read"]
    out, warnings = [], []
    for k, line in enumerate(f.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split("#")
        try:
            start = float(parts[2]) if len(parts) > 2 and parts[2].strip() else 0.0
            end = float(parts[3]) if len(parts) > 3 and parts[3].strip() else 0.0
        except ValueError:
            warnings.append(f"{f}: line {k}: start/end are not numbers; caption kept for the whole motion")
            start = end = 0.0
        start, end = (0.0, 0.0) if not (np.isfinite(start) and np.isfinite(end)) else (start, end)
        out.append(
            {"text": parts[0].strip(), "tokens": parts[1].strip() if len(parts) > 1 else "", "start": start, "end": end}
        )
    return [c for c in out if c["text"]], warnings


def official_split(path: Path) -> str | None:
    """train / val / test when an official list beside the folder names this id."""
    root = dataset_root(path)
    for split, name in SPLIT_FILES.items():
        f = root / name
        if is_file(f) and f.stat().st_size <= MAX_LIST_BYTES:
            ids = {ln.strip() for ln in f.read_text(encoding="utf-8", errors="replace").splitlines()}
            if path.stem in ids:
                return split
    return None


def joints_to_points(xyz: np.ndarray) -> dict[str, np.ndarray]:
    """(T, 22, 3) SMPL joints -> canonical body points."""
    pts = {bp: xyz[:, J[j]].astype(np.float64) for bp, j in POINT_JOINTS.items()}
    chain = [xyz[:, J[j]].astype(np.float64) for j in SPINE_CHAIN]
    pts["Spine"] = along_chain(chain, SPINE_FRACTION)
    pts["Chest"] = along_chain(chain, CHEST_FRACTION)
    return pts


def read_joints(path: Path) -> np.ndarray:
    h = _header(path)
    if h is None:
        raise AdapterError(path, "not a NumPy .npy file (bad magic or header)")
    dtype, shape = h
    if dtype.hasobject:
        raise AdapterError(path, "holds Python objects (needs pickle, which animgan never loads)")
    if not (dtype.kind == "f" and len(shape) == 3 and shape[1:] == (22, 3)):
        raise AdapterError(path, f"array {dtype} {shape}, expected float (T, 22, 3) HumanML3D joints")
    if not 1 <= shape[0] <= MAX_FRAMES:
        raise AdapterError(path, f"{shape[0]} frames (limit {MAX_FRAMES})")
    try:
        xyz = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise AdapterError(path, f"unreadable array: {e}") from None
    xyz = np.asarray(xyz, dtype=np.float64)
    if not np.isfinite(xyz).all(axis=(1, 2)).any():
        raise AdapterError(path, "no frame has finite joint positions")
    at = limits.first_over(xyz, limits.MAX_POSITION_M)  # corrupt numbers: refused before any sum overflows
    if at is not None:
        raise AdapterError(
            path,
            f"frame {at[0]}: a joint at {xyz[at]:g} m lies over {limits.MAX_POSITION_M:g} m from the origin (corrupt data)",
        )
    return xyz


def read_takes(path: str | Path, **_: object) -> Iterator[Take]:
    """Adapter entry point: one HumanML3D joints file -> one take (20 fps, metres, Y up)."""
    path = Path(path)
    xyz = read_joints(path)
    caps, warnings = captions(path)
    side, side_warnings = read_labels_sidecar(path)
    split = official_split(path)
    meta = {
        "humanml3d_id": path.stem,
        "take_id": str(side.get("take") or take_id(path)),
        "mirrored": path.stem != take_id(path),
        "source_frames": len(xyz),
        "captions": [{k: c[k] for k in ("text", "start", "end")} for c in caps],
    }
    if split:
        meta["official_split"] = split
    prov = Provenance(
        source="humanml3d",
        dataset=str(side.get("dataset") or "humanml3d"),
        source_path=str(path),
        source_sha256=sha256_file(path),
        label=side.get("label"),
        style=side.get("style"),
        subject=side.get("subject"),
        text=[c["text"] for c in caps],
        meta=meta,
    )
    yield Take(
        points=joints_to_points(xyz),
        times=np.arange(len(xyz)) / FPS,
        source_fps=FPS,
        provenance=prov,
        warnings=warnings + side_warnings,
    )


def companions(path: Path) -> list[Path]:
    """The captions, the official split lists and the labels sidecar: an edit relabels or
    re-splits the take."""
    root = dataset_root(path)
    return [root / "texts" / f"{path.stem}.txt", path.with_suffix(".labels.json")] + [
        root / name for name in SPLIT_FILES.values()
    ]


ADAPTER = register(Adapter(name="humanml3d", extensions=(".npy",), read=read_takes, sniff=sniff, companions=companions))
