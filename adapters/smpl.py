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

Joint positions come from FK of the axis-angle rotations over a joint template (the body is
`animgan.adapters.smpl_body`): the mean-shape SMPL template shipped as `smpl_template.json` (origin
cited there), or, with the read option `body_model=PATH` (`animgan build --body-model`), the user's
own SMPL / SMPL-H / SMPL-X `.npz` (`v_template`, `shapedirs`, `J_regressor`, read without pickle)
with the take's `betas`, so each subject keeps their own proportions.  As SMPL does, the pelvis is
the template's pelvis plus `trans`, unrotated.  Every file is loaded with `allow_pickle=False`
(`animgan.adapters.smpl_files`): one that needs pickle is refused with that reason.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

import numpy as np

from animgan.adapters import labels
from animgan.adapters.base import Adapter, AdapterError, labels_sidecar, read_labels_sidecar, register
from animgan.adapters.smpl_body import BODY_JOINTS, PARENTS, forward_kinematics, load_body_model, rest_joints, to_points
from animgan.adapters.smpl_files import TORCH_SUFFIXES, load_arrays, npz_members, torch_pickle
from animgan.core import limits
from animgan.core.files import sha256_file
from animgan.core.motion import Provenance, Take

Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
CAMERA_TO_Y_UP = np.diag([1.0, -1.0, -1.0])  # x right, y down, z forward -> y up (a turn about X)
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


def sniff(path: Path) -> bool:
    """An .npz with AMASS's or the video-mocap layout's arrays (read from the zip directory), or
    a torch file whose pickle names the SMPL parameters (GVHMR's `smpl_params_global`, ...):
    another model's checkpoint is not claimed."""
    if path.suffix.lower() in TORCH_SUFFIXES:
        raw = torch_pickle(path)
        return raw is not None and all(k.encode() in raw for k in VIDEO_KEYS)
    keys = npz_members(path)
    return AMASS_KEYS <= keys or VIDEO_KEYS <= keys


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
    _check_rate(path, fps, "mocap_framerate")
    rot = np.zeros((len(poses), len(PARENTS), 3))
    rot[:, :BODY_JOINTS] = poses[:, : BODY_JOINTS * 3].reshape(-1, BODY_JOINTS, 3)
    if poses.shape[1] == 72:  # SMPL's own hand joints
        rot[:, BODY_JOINTS:] = poses[:, 66:72].reshape(-1, 2, 3)
    return rot, trans, fps, POSE_LAYOUTS[poses.shape[1]], "z"


def _check_rate(path: Path, fps: float, what: str) -> None:
    why = limits.rate_problem(fps, what)
    if why:
        raise AdapterError(path, why)


def _check_magnitudes(path: Path, track: int, rot: np.ndarray, trans: np.ndarray) -> None:
    """Refuse an axis angle beyond limits.MAX_ROTATION_RAD or a translation beyond
    limits.MAX_POSITION_M: corrupt numbers, read as a glitch of the motion or overflowing the
    kinematics."""
    checks = ((rot, limits.MAX_ROTATION_RAD, "pose", "rad"), (trans, limits.MAX_POSITION_M, "translation", "m"))
    for values, bound, what, unit in checks:
        at = limits.first_over(values, bound)
        if at is not None:
            raise AdapterError(
                path,
                f"track {track}: frame {at[0]}: {what} value {values[at]:g} {unit} is beyond "
                f"{bound:,.0f} {unit}: corrupt data",
            )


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
    _check_rate(path, fps, "fps")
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
    d = load_arrays(path)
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
    side, side_warnings = read_labels_sidecar(path)  # animgan's own labels (the sample corpus writes them)
    lab.update({k: str(side[k]) for k in ("dataset", "subject", "take") if side.get(k)})
    text: list[str] = []
    cmu = _cmu_trial(path)
    if cmu and not side.get("label"):  # AMASS's CMU takes keep CMU's trial descriptions
        desc = labels.cmu_description(_cmu_folders(path), *cmu)
        if desc:
            side = {**side, "label": desc}
            text = [desc]
    rest = rest_joints(model, betas)
    digest = sha256_file(path)
    for track, (rot, trans, fps, layout, axis) in enumerate(tracks):
        if not (np.isfinite(rot).all() and np.isfinite(trans).all()):
            raise AdapterError(path, f"track {track}: non-finite pose or translation values")
        _check_magnitudes(path, track, rot, trans)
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
            points=to_points(pos, world, frame),
            times=np.arange(len(rot)) / fps,
            source_fps=fps,
            provenance=prov,
            warnings=list(side_warnings),
        )


def _cmu_trial(path: Path) -> tuple[int, int] | None:
    """(subject, trial) of an AMASS CMU take (`CMU/<subject>/<subject>_<trial>_poses.npz`)."""
    if path.parent.parent.name.upper() != "CMU":
        return None
    m = labels.CMU_STEM.match(path.stem[: -len("_poses")] if path.stem.endswith("_poses") else path.stem)
    return (int(m.group(1)), int(m.group(2))) if m else None


def _cmu_folders(path: Path) -> list[Path]:
    """Where a CMU description table may sit: the subject's folder, the CMU folder, AMASS's root."""
    return [path.parent, path.parent.parent, path.parent.parent.parent]


def companions(path: Path) -> list[Path]:
    """AMASS's per-subject `shape.npz` (betas) beside the takes, animgan's labels sidecar and,
    for a CMU take, the CMU description tables that may label it."""
    files = [path.parent / "shape.npz", path.with_suffix(".labels.json")]
    return files + (labels.cmu_tables(_cmu_folders(path)) if _cmu_trial(path) else [])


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
