"""SMPL-family pose parameters: AMASS `.npz` takes and the per-frame SMPL parameters that video
mocap tools (GVHMR, WHAM, 4D-Humans exports) write as `.npz`.

AMASS (`<sub-dataset>/<subject>/<take>_poses.npz`): `poses` (T x 156 SMPL-H: root 3, body 63,
hands 90; T x 66 body only; T x 72 SMPL; T x 165 SMPL-X: root, body, jaw, eyes, hands),
`trans` (T x 3, m), `betas`, `mocap_framerate` or `mocap_frame_rate`, `gender`; world Z up.
`shape.npz` (betas only) beside a subject's takes is a known companion, not a take.

Video mocap (`*.npz` with `global_orient` (T x 3), `body_pose` (T x 63 / 69 or T x 21|23 x 3),
`transl` (T x 3), optional `betas`, `fps`, `frame` ("world", Y up; or "camera": x right, y down,
z forward) and `up` ("y" or "z")): a leading person axis (P x T x ...) gives one track a person.
The same in a torch file (`*.pt`, GVHMR's `smpl_params_global` / `smpl_params_incam` nesting
included), loaded with `torch.load(weights_only=True)` only: tensors and plain containers.

Joint positions come from FK of the axis-angle rotations over a joint template: the mean-shape
SMPL template shipped as `smpl_template.json` (origin cited there), or, with the read option
`body_model=PATH` (`animgan build --body-model`), the user's own SMPL / SMPL-H / SMPL-X `.npz`
(`v_template`, `shapedirs`, `J_regressor`, read without pickle) with the take's `betas`, so each
subject keeps their own proportions.  As SMPL does, the pelvis is the template's pelvis plus
`trans`, unrotated.  Every file is loaded with `allow_pickle=False`: one that needs pickle is
refused with that reason.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from tokenize import TokenError
from typing import Any, Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.adapters import bvh
from animgan.adapters.base import Adapter, AdapterError, labels_sidecar, npy_header, register
from animgan.core.files import sha256_file
from animgan.core.motion import Provenance, Take
from animgan.ops.retarget import CHEST_FRACTION, SPINE_FRACTION, along_chain

_TEMPLATE = json.loads((Path(__file__).with_name("smpl_template.json")).read_text())
JOINTS: tuple[str, ...] = tuple(_TEMPLATE["joints"])
PARENTS: tuple[int, ...] = tuple(_TEMPLATE["parents"])
MEAN_REST = np.asarray(_TEMPLATE["rest_m"], dtype=np.float64)  # (24, 3), Y up
J = {n: i for i, n in enumerate(JOINTS)}
BODY_JOINTS = 22  # pelvis .. right_wrist: what every SMPL family member shares
MAX_FRAMES = 10_000_000
# np.savez stores arrays as they are and savez_compressed packs motion ~2-4x: a file that unpacks
# to over 100x its size (and 64 MB) is refused before anything is decompressed
UNPACK_RATIO = 100
MAX_UNPACKED_FLOOR = 64 << 20
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
CAMERA_TO_Y_UP = np.diag([1.0, -1.0, -1.0])  # x right, y down, z forward -> y up (a turn about X)
# canonical body point <- SMPL joint (SMPL's "foot" is the ball of the foot; its "hand" the
# middle of the palm), Spine/Chest along the spine chain; the rest from the joints' rotations
POINT_JOINTS = {
    "Hips": "pelvis",
    "Neck": "neck",
    "Head": "head",
    "LeftShoulder": "left_collar",
    "LeftArm": "left_shoulder",
    "LeftForeArm": "left_elbow",
    "LeftHand": "left_wrist",
    "LeftHandEnd": "left_hand",
    "RightShoulder": "right_collar",
    "RightArm": "right_shoulder",
    "RightForeArm": "right_elbow",
    "RightHand": "right_wrist",
    "RightHandEnd": "right_hand",
    "LeftUpLeg": "left_hip",
    "LeftLeg": "left_knee",
    "LeftFoot": "left_ankle",
    "LeftToeBase": "left_foot",
    "RightUpLeg": "right_hip",
    "RightLeg": "right_knee",
    "RightFoot": "right_ankle",
    "RightToeBase": "right_foot",
}
SPINE_CHAIN = ("pelvis", "spine1", "spine2", "spine3", "neck")
# points off a joint along a rest-pose direction, carried by that joint's rotation (metres)
MARKERS = {
    "HeadTop": ("head", (0.0, 0.15, 0.0)),
    "HeadFront": ("head", (0.0, 0.0, 0.10)),
    "LeftHandUp": ("left_wrist", (0.0, 0.05, 0.0)),
    "RightHandUp": ("right_wrist", (0.0, 0.05, 0.0)),
    "LeftToeEnd": ("left_foot", (0.0, 0.0, 0.05)),
    "RightToeEnd": ("right_foot", (0.0, 0.0, 0.05)),
}
POSE_LAYOUTS = {66: "smplh-body", 72: "smpl", 156: "smplh", 165: "smplx"}
# AMASS's recommended split by sub-dataset (the `amass_splits` of the AMASS repository's data
# preparation tutorial, as VPoser and later work use it); names match case-insensitively, by prefix
# for the collections AMASS later renamed (BMLrub, BMLmovi, BMLhandball for BML).
AMASS_SPLITS = {
    "val": ("HumanEva", "MPI_HDM05", "HDM05", "SFU", "MPI_mosh", "MoSh"),
    "test": ("Transitions_mocap", "Transitions", "SSM_synced", "SSM"),
    "train": (
        "CMU",
        "MPI_Limits",
        "PosePrior",
        "TotalCapture",
        "Eyes_Japan_Dataset",
        "KIT",
        "BML",
        "EKUT",
        "TCD_handMocap",
        "TCDHands",
        "ACCAD",
    ),
}


def amass_split(sub_dataset: str) -> str | None:
    """The split AMASS recommends for a sub-dataset folder name, or None when it names none."""
    name = sub_dataset.lower()
    for split, names in AMASS_SPLITS.items():
        if any(name == n.lower() or (n == "BML" and name.startswith("bml")) for n in names):
            return split
    return None


AMASS_KEYS = {"poses", "trans"}
VIDEO_KEYS = {"global_orient", "body_pose", "transl"}


# ------------------------------------------------------------------------------ the body model
def forward_kinematics(rotvec: np.ndarray, trans: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SMPL FK: (T, 24, 3) axis-angle local rotations, (T, 3) translation, (24, 3) rest joints ->
    world joint positions (T, 24, 3) and world rotations (T, 24, 3, 3).  Vectorised over frames."""
    T = len(rotvec)
    local = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(T, len(PARENTS), 3, 3)
    world = np.empty_like(local)
    pos = np.empty((T, len(PARENTS), 3))
    for j, p in enumerate(PARENTS):  # 24 joints, every frame at once
        if p < 0:
            world[:, j] = local[:, j]
            pos[:, j] = rest[j] + trans  # the pelvis plus trans, unrotated (as SMPL does)
        else:
            world[:, j] = world[:, p] @ local[:, j]
            pos[:, j] = pos[:, p] + world[:, p] @ (rest[j] - rest[p])
    return pos, world


def load_body_model(path: str | Path) -> dict[str, np.ndarray]:
    """A user's SMPL / SMPL-H / SMPL-X model `.npz` (the official releases' keys), without pickle."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            model = {k: np.asarray(z[k], dtype=np.float64) for k in ("v_template", "shapedirs", "J_regressor")}
    except KeyError as e:
        raise AdapterError(path, f"body model has no {e.args[0]!r} array (expected SMPL-family .npz)") from None
    except ValueError as e:
        why = (
            "needs pickle (a .pkl model or a sparse regressor); convert it to plain arrays"
            if "allow_pickle" in str(e) or "Object arrays" in str(e)
            else str(e)
        )
        raise AdapterError(path, f"body model unreadable: {why}") from None
    except (OSError, zipfile.BadZipFile) as e:
        raise AdapterError(path, f"body model unreadable: {e}") from None
    v, sd, jr = model["v_template"], model["shapedirs"], model["J_regressor"]
    if (
        v.ndim != 2
        or v.shape[1] != 3
        or sd.shape[:2] != v.shape
        or jr.ndim != 2
        or jr.shape[1] != len(v)
        or jr.shape[0] < BODY_JOINTS
    ):
        raise AdapterError(
            path, f"body model arrays do not fit: v_template {v.shape}, shapedirs {sd.shape}, J_regressor {jr.shape}"
        )
    return model


def rest_joints(model: dict[str, np.ndarray] | None, betas: np.ndarray | None) -> np.ndarray:
    """The (24, 3) rest joints: the model's regressed joints for `betas` (body joints; the hand
    points placed as the template places them off the wrists), else the mean-shape template."""
    if model is None:
        return MEAN_REST.copy()
    b = np.zeros(model["shapedirs"].shape[2]) if betas is None else np.asarray(betas, dtype=np.float64).ravel()
    n = min(len(b), model["shapedirs"].shape[2])
    verts = model["v_template"] + model["shapedirs"][:, :, :n] @ b[:n]
    joints = model["J_regressor"] @ verts
    rest = MEAN_REST.copy()
    rest[:BODY_JOINTS] = joints[:BODY_JOINTS]
    for hand, wrist in ((J["left_hand"], J["left_wrist"]), (J["right_hand"], J["right_wrist"])):
        rest[hand] = rest[wrist] + MEAN_REST[hand] - MEAN_REST[wrist]
    return rest


def to_points(pos: np.ndarray, world: np.ndarray, up: np.ndarray) -> dict[str, np.ndarray]:
    """World joints and rotations (the file's frame) -> canonical body points, Y up."""
    pts = {bp: pos[:, J[j]] @ up.T for bp, j in POINT_JOINTS.items()}
    chain = [pos[:, J[j]] @ up.T for j in SPINE_CHAIN]
    pts["Spine"] = along_chain(chain, SPINE_FRACTION)
    pts["Chest"] = along_chain(chain, CHEST_FRACTION)
    for name, (joint, offset) in MARKERS.items():
        pts[name] = (pos[:, J[joint]] + world[:, J[joint]] @ np.asarray(offset)) @ up.T
    return pts


# ---------------------------------------------------------------------------------- the files
def _members(path: Path) -> set[str]:
    try:
        with zipfile.ZipFile(path) as z:
            return {n[:-4] for n in z.namelist() if n.endswith(".npy")}
    except (OSError, zipfile.BadZipFile):
        return set()


TORCH_SUFFIXES = (".pt", ".pth")


def _torch_pickle(path: Path) -> bytes | None:
    """The raw pickle stream of a torch.save zip (`<name>/data.pkl`), read as bytes, never run."""
    try:
        with zipfile.ZipFile(path) as z:
            name = next((n for n in z.namelist() if n.endswith("/data.pkl") or n == "data.pkl"), None)
            if name is None or z.getinfo(name).file_size > 1 << 20:
                return None
            return z.read(name)
    except (OSError, zipfile.BadZipFile, KeyError):
        return None


def sniff(path: Path) -> bool:
    """An .npz with AMASS's or the video-mocap layout's arrays (read from the zip directory), or
    a torch file whose pickle names the SMPL parameters (GVHMR's `smpl_params_global`, ...):
    another model's checkpoint is not claimed."""
    if path.suffix.lower() in TORCH_SUFFIXES:
        raw = _torch_pickle(path)
        return raw is not None and all(k.encode() in raw for k in VIDEO_KEYS)
    keys = _members(path)
    return AMASS_KEYS <= keys or VIDEO_KEYS <= keys


def _frames_in(z: zipfile.ZipFile, member: str) -> int:
    """The first dimension an .npz member's header declares, without reading its data."""
    with z.open(member + ".npy") as f:
        header = npy_header(f)
    if header is None:
        raise ValueError(f"{member} has no readable array header")
    dtype, shape = header
    if dtype.hasobject:
        raise ValueError(f"{member} holds Python objects")
    return shape[0] if shape else 1


def _load_torch(path: Path) -> dict[str, np.ndarray]:
    """A torch file of SMPL parameters, with `torch.load(weights_only=True)` (tensors and plain
    containers only: anything else in it is refused, never built).  GVHMR's layout nests them:
    `smpl_params_global` (world, Y up) is used, else `smpl_params_incam` (the camera's frame)."""
    try:
        import torch
    except ImportError:
        raise AdapterError(path, "reading a torch file needs torch (pip install 'animgan[train]')") from None
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises UnpicklingError, RuntimeError, EOFError, zip errors, ...
        raise AdapterError(
            path, f"not loadable as plain tensors (weights_only): {str(e).splitlines()[0][:200]}"
        ) from None
    if not isinstance(obj, dict):
        raise AdapterError(path, f"holds a {type(obj).__name__}, not a dict of SMPL parameters")
    params, frame = obj, None
    for key, where in (("smpl_params_global", "world"), ("smpl_params_incam", "camera")):
        if isinstance(obj.get(key), dict):
            params, frame = obj[key], where
            break
    out = {
        k: (v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else np.asarray(v))
        for k, v in params.items()
        if isinstance(v, (torch.Tensor, int, float, str))
    }
    for k in ("fps", "frame", "up"):
        if k in obj and k not in out and isinstance(obj[k], (int, float, str)):
            out[k] = np.asarray(obj[k])
    if frame is not None:
        out["frame"] = np.asarray(frame)
    return out


def _load(path: Path) -> dict[str, np.ndarray]:
    if path.suffix.lower() in TORCH_SUFFIXES:
        return _load_torch(path)
    try:
        with zipfile.ZipFile(path) as z:
            unpacked = sum(i.file_size for i in z.infolist())
            if unpacked > max(MAX_UNPACKED_FLOOR, UNPACK_RATIO * path.stat().st_size):
                raise AdapterError(
                    path,
                    f"its arrays unpack to {unpacked} bytes from {path.stat().st_size} "
                    f"(over {UNPACK_RATIO}x: a zip bomb, or not a motion file)",
                )
            for m in ("poses", "trans", "global_orient", "body_pose", "transl"):
                if m + ".npy" in z.namelist() and _frames_in(z, m) > MAX_FRAMES:
                    raise AdapterError(path, f"{m} declares over {MAX_FRAMES} frames")
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (SyntaxError, TypeError, TokenError) as e:  # a header numpy cannot parse
        raise AdapterError(path, f"unreadable .npz: an array header is malformed ({e})") from None
    except ValueError as e:
        if "allow_pickle" in str(e) or "Object arrays" in str(e) or "Python objects" in str(e):
            raise AdapterError(
                path, "an array holds Python objects (needs pickle, which animgan never loads)"
            ) from None
        raise AdapterError(path, f"unreadable .npz: {e}") from None
    except (OSError, EOFError, zipfile.BadZipFile) as e:
        raise AdapterError(path, f"unreadable .npz: {e}") from None


def _scalar(d: dict, *keys: str) -> float | None:
    for k in keys:
        if k in d:
            try:
                v = float(np.asarray(d[k]).ravel()[0])
            except (ValueError, TypeError, IndexError):
                continue
            if np.isfinite(v) and v > 0:
                return v
    return None


def _text(d: dict, key: str) -> str | None:
    if key not in d:
        return None
    v = np.asarray(d[key]).ravel()
    if not len(v):
        return None
    v = v[0]
    return (v.decode(errors="replace") if isinstance(v, bytes) else str(v)).strip() or None


def layout_labels(path: Path) -> dict:
    """Sub-dataset, subject and take from AMASS's folder layout (`CMU/01/01_01_poses.npz`)."""
    stem = path.stem[: -len("_poses")] if path.stem.endswith("_poses") else path.stem
    subject_dir, sub_dir = path.parent, path.parent.parent
    # AMASS names its takes *_poses.npz and keeps a shape.npz per subject folder
    amass_layout = path.stem.endswith("_poses") or (subject_dir / "shape.npz").is_file()
    if amass_layout and sub_dir != subject_dir and sub_dir.name and subject_dir.name:
        return {
            "dataset": sub_dir.name,
            "subject": subject_dir.name,
            "take": f"{sub_dir.name}/{subject_dir.name}/{stem}",
            "official_split": amass_split(sub_dir.name),
        }
    return {"dataset": subject_dir.name or "amass", "subject": None, "take": stem}


def _poses(path: Path, d: dict) -> tuple[np.ndarray, np.ndarray, float, str, str]:
    """-> (rotvec (T, 24, 3), trans (T, 3), fps, layout, up axis) of an AMASS file."""
    poses = np.asarray(d["poses"], dtype=np.float64)
    trans = np.asarray(d["trans"], dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] not in POSE_LAYOUTS:
        raise AdapterError(
            path, f"poses has shape {poses.shape}: expected T x 66, 72, 156 or 165 (SMPL-H body, SMPL, SMPL-H, SMPL-X)"
        )
    if trans.shape != (len(poses), 3):
        raise AdapterError(path, f"trans has shape {trans.shape}, poses {len(poses)} frames")
    fps = _scalar(d, "mocap_framerate", "mocap_frame_rate")
    if fps is None:
        raise AdapterError(path, "no frame rate (mocap_framerate or mocap_frame_rate)")
    rot = np.zeros((len(poses), len(PARENTS), 3))
    rot[:, :BODY_JOINTS] = poses[:, : BODY_JOINTS * 3].reshape(-1, BODY_JOINTS, 3)
    if poses.shape[1] == 72:  # SMPL's own hand joints
        rot[:, BODY_JOINTS:] = poses[:, 66:72].reshape(-1, 2, 3)
    return rot, trans, fps, POSE_LAYOUTS[poses.shape[1]], "z"


def _video_tracks(
    path: Path, d: dict, up: str | None, fps: float | None = None
) -> Iterator[tuple[np.ndarray, np.ndarray, float, str, str]]:
    go = np.asarray(d["global_orient"], dtype=np.float64)
    body = np.asarray(d["body_pose"], dtype=np.float64)
    transl = np.asarray(d["transl"], dtype=np.float64)
    if go.ndim == 2:  # one person: add the person axis
        go, body, transl = go[None], body[None], transl[None]
    if go.ndim != 3 or go.shape[-1] != 3:
        raise AdapterError(
            path, f"global_orient has shape {np.asarray(d['global_orient']).shape}, expected (T, 3) or (persons, T, 3)"
        )
    P, T = go.shape[:2]
    body = body.reshape(P, T, -1)
    if body.shape[-1] not in (63, 69) or transl.shape != (P, T, 3):
        raise AdapterError(
            path,
            f"body_pose {np.asarray(d['body_pose']).shape} / transl "
            f"{np.asarray(d['transl']).shape} do not fit global_orient {go.shape}",
        )
    fps = _scalar(d, "fps", "mocap_framerate", "mocap_frame_rate", "frame_rate") or _scalar({"fps": fps}, "fps")
    if fps is None:
        raise AdapterError(
            path,
            'no frame rate (an fps, mocap_framerate or frame_rate array, or "fps" in '
            f"{path.with_suffix('.labels.json').name})",
        )
    frame = (_text(d, "frame") or "world").lower()
    if frame not in ("world", "camera"):
        raise AdapterError(path, f"frame {frame!r} is neither world nor camera")
    axis = "camera" if frame == "camera" else (up or _text(d, "up") or "y").lower()
    if axis not in ("y", "z", "camera"):
        raise AdapterError(path, f"up axis {axis!r} is neither y nor z")
    for p in range(P):
        rot = np.zeros((T, len(PARENTS), 3))
        rot[:, 0] = go[p]
        rot[:, 1 : 1 + body.shape[-1] // 3] = body[p].reshape(T, -1, 3)
        yield rot, transl[p], fps, "smpl" if body.shape[-1] == 69 else "smplx-body", axis


def read_takes(
    path: str | Path, up: str | None = None, body_model: str | Path | None = None, **_: object
) -> Iterator[Take]:
    """Adapter entry point: one AMASS take, or one track per person of a video-mocap file."""
    path = Path(path)
    d = _load(path)
    model = load_body_model(body_model) if body_model else None
    betas = None
    if "betas" in d:  # per take, or per frame (video mocap): their mean
        b = np.asarray(d["betas"], dtype=np.float64)
        betas = b.reshape(-1, b.shape[-1]).mean(axis=0) if b.ndim > 1 else b.ravel()
    if AMASS_KEYS <= d.keys():
        tracks = [_poses(path, d)]
        kind = "amass"
        if up not in (None, "z"):
            tracks = [(r, t, f, lay, up) for r, t, f, lay, _ in tracks]
    elif VIDEO_KEYS <= d.keys():
        tracks = list(_video_tracks(path, d, up, labels_sidecar(path).get("fps")))
        kind = "video-smpl"
    else:
        raise AdapterError(path, "neither AMASS (poses, trans) nor SMPL parameters (global_orient, body_pose, transl)")
    lab: dict[str, Any] = (
        layout_labels(path)
        if kind == "amass"
        else {"dataset": path.parent.name or "smpl", "subject": None, "take": path.stem}
    )
    side = labels_sidecar(path)  # animgan's own labels (the sample corpus writes them)
    lab.update({k: str(side[k]) for k in ("dataset", "subject", "take") if side.get(k)})
    text: list[str] = []
    cmu = _cmu_trial(path)
    if cmu and not side.get("label"):  # AMASS's CMU takes keep CMU's trial descriptions
        desc = bvh.cmu_description(_cmu_folders(path), *cmu)
        if desc:
            side = {**side, "label": desc}
            text = [desc]
    rest = rest_joints(model, betas)
    digest = sha256_file(path)
    for track, (rot, trans, fps, layout, axis) in enumerate(tracks):
        if not (np.isfinite(rot).all() and np.isfinite(trans).all()):
            raise AdapterError(path, f"track {track}: non-finite pose or translation values")
        if len(rot) < 1:
            raise AdapterError(path, f"track {track}: no frames")
        pos, world = forward_kinematics(rot, trans, rest)
        frame = {"z": Z_UP_TO_Y_UP, "y": np.eye(3), "camera": CAMERA_TO_Y_UP}[axis]
        meta = {
            "smpl_kind": kind,
            "smpl_layout": layout,
            "source_frames": len(rot),
            "up_axis": axis,
            "take_id": lab["take"],
            "gender": _text(d, "gender"),
            "body_shape": (
                f"betas applied to the body model {Path(body_model).name}"
                if model is not None and body_model is not None
                else "mean shape (the SMPL neutral template; betas not applied)"
            ),
        }
        if lab.get("official_split"):
            meta["official_split"] = lab["official_split"]
        prov = Provenance(
            source="smpl",
            dataset=lab["dataset"],
            source_path=str(path),
            source_sha256=digest,
            subject=lab["subject"],
            label=side.get("label"),
            style=side.get("style"),
            text=list(text),
            track=track,
            meta=meta,
            group_id=f"{digest[:16]}:persons" if len(tracks) > 1 else None,
        )
        yield Take(
            points=to_points(pos, world, frame), times=np.arange(len(rot)) / fps, source_fps=fps, provenance=prov
        )


def _cmu_trial(path: Path) -> tuple[int, int] | None:
    """(subject, trial) of an AMASS CMU take (`CMU/<subject>/<subject>_<trial>_poses.npz`)."""
    if path.parent.parent.name.upper() != "CMU":
        return None
    m = bvh.CMU_STEM.match(path.stem[: -len("_poses")] if path.stem.endswith("_poses") else path.stem)
    return (int(m.group(1)), int(m.group(2))) if m else None


def _cmu_folders(path: Path) -> list[Path]:
    """Where a CMU description table may sit: the subject's folder, the CMU folder, AMASS's root."""
    return [path.parent, path.parent.parent, path.parent.parent.parent]


def companions(path: Path) -> list[Path]:
    """AMASS's per-subject `shape.npz` (betas) beside the takes, animgan's labels sidecar and,
    for a CMU take, the CMU description tables that may label it."""
    files = [path.parent / "shape.npz", path.with_suffix(".labels.json")]
    return files + (bvh.cmu_tables(_cmu_folders(path)) if _cmu_trial(path) else [])


def dependencies(options: dict) -> list[Path]:
    return [Path(options["body_model"])] if options.get("body_model") else []


ADAPTER = register(
    Adapter(
        name="smpl",
        extensions=(".npz",) + TORCH_SUFFIXES,
        read=read_takes,
        sniff=sniff,
        companions=companions,
        dependencies=dependencies,
    )
)
