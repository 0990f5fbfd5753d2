"""OpenPose 2D keypoint JSON and st-gcn Kinetics-skeleton JSON -> lifted 3D -> one take per person.

Inputs (docs/formats.md#openpose):
- OpenPose `--write_json` output: one JSON per frame, `{"people": [{"pose_keypoints_2d": [x, y, c,
  ...]}]}` in pixels, BODY_25 (75 values) or COCO-18 (54), told apart by length.  BODY_25B has the
  same length as BODY_25 and a different order; its files cannot be told apart by content, so
  they would be misread - not supported.
- st-gcn Kinetics-skeleton: one JSON per clip, `{"data": [{"frame_index", "skeleton": [{"pose":
  36 values in [0, 1], "score": 18}]}], "label", "label_index"}`, COCO-18 on 340 x 256 video.

How the build sees an OpenPose clip: the build lists files, an OpenPose clip is a folder of
frame files.  Frame files are grouped by folder and by name with the frame number (the last run
of digits) taken out - `clip_000000000012_keypoints.json` and `012.json` both work, and several
videos' frames can share a folder (`animgan.adapters.openpose_files` groups and parses them).
`sniff` claims only the first frame file (lowest number) of each group, and reading it (or any
frame of the group) reads the whole group as one clip; the other frame files are its companions:
counted as read, not listed as unreadable.  The build caches and de-duplicates a clip by
`fingerprint`: the hash of every frame file of the group, which is also the take's
`source_sha256`, so a changed later frame is picked up.

People: OpenPose's person index is not stable across frames, so people are tracked by proximity
(`animgan.ops.tracks`: Hungarian assignment on the mean distance of the points two poses share,
relative to the track's size); each track is one take.  Tracks shorter than `min_track_s` (1 s)
are dropped: OpenPose's spurious partial detections come and go within a few frames.

Lifting: the 2D track is sampled by time to the lifter's rate (5 fps, linear, over gaps of up
to `max_gap_s`), lifted by `animgan.adapters.lifter.Lifter` (ONNX, onnxruntime), and the 25
lifted points become body points.  The lifter is found by the `lifter=` option, the
ANIMGAN_LIFTER environment variable, or ~/.cache/animgan/models/lifter.onnx; it is never trained
here.  The lifted points are inferred for the whole body, hand and toe tips included, but the
tips carry no 2D evidence (COCO-18 has no hand or foot points), so they are not handed over: the
retargeter's defaults are as good and say so.

Root motion (rough, `root_motion="ground"`): height from the feet (the lowest lifted foot point
on the floor), sideways from the hip midpoint's image position over the image scale (a
least-squares fit of the lifted body onto the 2D points, pixels per metre), depth from that
scale under an assumed field of view across the image's longer side.  `"none"` keeps the hips
still.

Labels: Kinetics JSON carries its own (`label`, else `label_index` looked up in a
`kinetics_skeleton_label_name.txt` beside the file).  An OpenPose folder takes them from a
sidecar `labels.json` inside it or `<folder>.labels.json` beside it (label, style, subject, text).
"""

from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path
from typing import Iterator

import numpy as np

from animgan.adapters.base import Adapter, AdapterError, label_provenance, read_label_sidecar, register
from animgan.adapters.openpose_files import (
    KINETICS_SIZE,
    content_kind,
    frame_group,
    frame_key,
    load_json,
    parse_kinetics,
    parse_openpose_frame,
    sniff,
)
from animgan.core import limits
from animgan.core import skeleton as sk
from animgan.core.files import sha256_file
from animgan.core.motion import Provenance, Take
from animgan.ops.tracks import resample_track, runs, smooth, track_people

ENV_VAR = "ANIMGAN_LIFTER"
DEFAULT_LIFTER = Path("~/.cache/animgan/models/lifter.onnx")
TRAIN_HINT = "train one with `animgan train-lifter SHARDS... -o {path}`"
KINETICS_FPS = 30.0
DEFAULT_FPS = 30.0
MIN_TRACK_S = 1.0
MAX_GAP_S = 0.5
DEFAULT_FOV_DEG = 60.0
# Lifted points handed to the retargeter: every joint below the root (placed from the image) and
# the head top; the other tips have no 2D evidence.
HANDED_OVER = sk.JOINTS[1:] + ("HeadTop",)
FOOT_POINTS = ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase", "LeftToeEnd", "RightToeEnd")
# COCO-18 index -> lifted point at the same place (for the image-scale fit).
SCALE_PAIRS = {
    1: "Neck",
    2: "RightArm",
    3: "RightForeArm",
    4: "RightHand",
    5: "LeftArm",
    6: "LeftForeArm",
    7: "LeftHand",
    8: "RightUpLeg",
    9: "RightLeg",
    10: "RightFoot",
    11: "LeftUpLeg",
    12: "LeftLeg",
    13: "LeftFoot",
}


# ------------------------------------------------------------------------------ lifting
def find_lifter(path: Path, lifter: str | os.PathLike | None):
    from animgan.adapters.lifter import Lifter

    model = lifter_path({"lifter": lifter})
    if not model.is_file():
        raise AdapterError(path, f"no 2D->3D lifter model at {model}: " + TRAIN_HINT.format(path=model))
    try:
        return Lifter(model)
    except ValueError as e:
        raise AdapterError(path, f"{e}; " + TRAIN_HINT.format(path=model)) from None


def image_scale(kp: np.ndarray, rel: dict[str, np.ndarray]) -> np.ndarray:
    """Pixels per metre (T,): least-squares fit of the lifted body's (X, -Y) onto the hip-centred
    2D points (image y is down)."""
    hip = 0.5 * (kp[:, 8, :2] + kp[:, 11, :2])
    img = np.stack([kp[:, i, :2] - hip for i in SCALE_PAIRS], axis=1)
    hip3 = 0.5 * (rel["LeftUpLeg"] + rel["RightUpLeg"])
    w = np.stack([(rel[n] - hip3)[:, :2] * (1.0, -1.0) for n in SCALE_PAIRS.values()], axis=1)
    m = np.stack([kp[:, i, 2] > 0 for i in SCALE_PAIRS], axis=1)
    num = np.sum(m * np.sum(img * w, axis=2), axis=1)
    den = np.sum(m * np.sum(w * w, axis=2), axis=1)
    return np.where(den > 1e-9, num / np.maximum(den, 1e-9), np.nan)


def root_track(
    kp: np.ndarray, rel: dict[str, np.ndarray], image_size: tuple[float, float], fov_deg: float, mode: str
) -> np.ndarray:
    """Hips positions (T, 3), upright camera frame (X right, Y up, Z toward the camera)."""
    T = len(kp)
    if mode == "none":
        return np.zeros((T, 3))
    feet = np.stack([rel[n][:, 1] for n in FOOT_POINTS], axis=1).min(axis=1)
    s = image_scale(kp, rel)
    s = np.where(np.isfinite(s) & (s > 1e-6), s, np.nanmedian(s) if np.isfinite(s).any() else 1.0)
    hip_u = 0.5 * (kp[:, 8, 0] + kp[:, 11, 0])
    f = max(image_size) / (2.0 * math.tan(math.radians(fov_deg) / 2))
    root = np.stack([(hip_u - image_size[0] / 2) / s, -feet, -f / s], axis=1)
    return smooth(root, window=5)


def lift_track(
    lifter, times: np.ndarray, kp: np.ndarray, image_size: tuple[float, float], fov_deg: float, root_motion: str
) -> dict[str, np.ndarray]:
    from animgan.ops.pose2d import OUTPUT_POINTS

    out = lifter.lift(kp).astype(np.float64)
    rel = {n: out[:, i] for i, n in enumerate(OUTPUT_POINTS)}
    root = root_track(kp, rel, image_size, fov_deg, root_motion)
    pts = {"Hips": root}
    for n in HANDED_OVER:
        pts[n] = root + rel[n]
    return pts


# ------------------------------------------------------------------------------ the adapter
def _folder_labels(folder: Path) -> dict:
    return read_label_sidecar(folder / "labels.json", folder.with_name(folder.name + ".labels.json"))


def _read_openpose(path: Path, fps: float) -> tuple[np.ndarray, list[np.ndarray], dict, str, str, dict]:
    if not path.is_file():
        raise AdapterError(path, "no such file")
    files = frame_group(path)  # the whole clip, in frame order, whichever frame was named
    frames, layouts, numbers = [], set(), []
    for k, f in enumerate(files):
        people, layout = parse_openpose_frame(f)
        frames.append(people)
        if layout:
            layouts.add(layout)
        num = frame_key(f)[1]
        numbers.append(k if num is None else num)
    if len(layouts) > 1:
        raise AdapterError(path, f"frames of this clip mix keypoint layouts: {', '.join(sorted(layouts))}")
    nums = np.asarray(numbers)
    if len(np.unique(nums)) != len(nums):
        raise AdapterError(path, "two frame files of this clip carry the same frame number")
    sha = hashlib.sha256("".join(sha256_file(f) for f in files).encode()).hexdigest()
    meta = {
        "layout": layouts.pop() if layouts else None,
        "frame_files": len(files),
        "first_frame": int(nums.min()),
        "last_frame": int(nums.max()),
        "fps": fps,
    }
    return (nums - nums.min()) / fps, frames, _folder_labels(path.parent), path.parent.name or "openpose", sha, meta


def read_takes(
    path: str | Path,
    *,
    lifter: str | os.PathLike | None = None,
    fps: float | None = None,
    image_size: tuple[float, float] | None = None,
    confidence_threshold: float = 0.1,
    max_gap_s: float = MAX_GAP_S,
    min_track_s: float = MIN_TRACK_S,
    root_motion: str = "ground",
    fov_deg: float = DEFAULT_FOV_DEG,
    **_: object,
) -> Iterator[Take]:
    """An OpenPose clip (given by its first frame file) or a Kinetics-skeleton JSON -> one take
    per tracked person."""
    path = Path(path)
    if root_motion not in ("ground", "none"):
        raise ValueError(f"root_motion must be 'ground' or 'none', not {root_motion!r}")
    kind = content_kind(path)
    if kind is None:
        raise AdapterError(path, "neither an OpenPose keypoint file nor a Kinetics-skeleton JSON")
    if fps is not None and (why := limits.rate_problem(fps)):
        raise AdapterError(path, why)
    model = find_lifter(path, lifter)
    size: tuple[float, float] | None  # the video's (width, height) in pixels
    if kind == "kinetics":
        rate = fps or KINETICS_FPS
        idx, frames, labels = parse_kinetics(path, load_json(path))
        times = (idx - idx[0]) / rate
        size = image_size or KINETICS_SIZE
        dataset, sha = path.parent.name or "kinetics", sha256_file(path)
        meta = {
            "layout": "COCO-18",
            "fps": rate,
            "image_size": list(size),
            "first_frame": int(idx[0]),
            "last_frame": int(idx[-1]),
        }
        if "label_index" in labels:
            meta["label_index"] = labels.pop("label_index")
    else:
        rate = fps or DEFAULT_FPS
        times, frames, labels, dataset, sha, meta = _read_openpose(path, rate)
        size = image_size
    for people in frames:
        low = people[..., 2] < confidence_threshold
        people[low] = 0.0  # OpenPose writes 0, 0, 0 for an unseen point
    if size is None:
        # without the video's size, its extent is bounded by the points seen (rough depth only)
        seen = [p[..., :2][p[..., 2] > 0] for p in frames if len(p)]
        allp = np.concatenate(seen) if seen else np.ones((1, 2))
        width, height = np.maximum(allp.max(axis=0), 1.0)
        size = (float(width), float(height))
        meta["image_size"] = "unknown (bounded by the keypoints)"
    sidecar_warnings = labels.pop("warnings", [])  # a label sidecar that could not be used
    prov_common = dict(
        source="openpose" if kind == "openpose" else "kinetics",
        dataset=dataset,
        source_path=str(path),
        source_sha256=sha,
        **label_provenance(labels),
    )
    n_takes = 0
    tracks = track_people(np.asarray(times, float), frames, max_gap_s)
    for person, (fr, poses) in enumerate(tracks):
        t = np.asarray(times, float)[fr]
        if t[-1] - t[0] < min_track_s:
            continue
        new_t, kp = resample_track(t, poses, model.fps, max_gap_s)
        torso = (kp[:, 1, 2] > 0) & (kp[:, 8, 2] > 0) & (kp[:, 11, 2] > 0)
        for a, b in runs(torso):
            if new_t[b - 1] - new_t[a] < min_track_s:
                continue
            pts = lift_track(model, new_t[a:b], kp[a:b], size, fov_deg, root_motion)
            prov = Provenance(
                **prov_common,
                track=n_takes,
                meta={
                    **meta,
                    "person_track": person,
                    "time_range": [float(new_t[a]), float(new_t[b - 1])],
                    "seen_fraction": float((kp[a:b, :, 2] > 0).mean()),
                    "lifter": model.path,
                    "root_motion": root_motion,
                    "lifted_at_fps": model.fps,
                },
            )
            n_takes += 1
            yield Take(
                points=pts,
                times=new_t[a:b],
                source_fps=model.fps,
                provenance=prov,
                warnings=[
                    "3D lifted from 2D keypoints by a learned model: depth and the "
                    "hidden side are inferred, not measured",
                    *sidecar_warnings,
                ],
            )
    if n_takes == 0:
        raise AdapterError(
            path,
            f"no person tracked for {min_track_s:g} s or more with neck and hips seen "
            f"({len(tracks)} track(s) in {len(frames)} frames)",
        )


def fingerprint(path: Path) -> str:
    """The clip's identity: every frame file of its group (Kinetics JSON: the file itself)."""
    files = frame_group(Path(path)) if content_kind(Path(path)) == "openpose" else (Path(path),)
    if len(files) <= 1:
        return sha256_file(path)
    return hashlib.sha256("".join(sha256_file(f) for f in files).encode()).hexdigest()


def size(path: Path) -> int:
    """The bytes of the clip: every frame file of its group (Kinetics JSON: the file itself).
    The memory and time bounds come from it: a 100,000-frame folder is no 2 kB input."""
    if content_kind(Path(path)) != "openpose":
        return os.path.getsize(path)
    return sum(os.path.getsize(f) for f in frame_group(Path(path)))


def companions(path: Path) -> list[Path]:
    """The folder's label sidecars, Kinetics' label-name table and, for an OpenPose clip, its
    later frame files (read with the first: counted as read, never listed as unreadable)."""
    folder = Path(path).parent
    frames = list(frame_group(Path(path))[1:]) if content_kind(Path(path)) == "openpose" else []
    return [
        folder / "labels.json",
        folder.with_name(folder.name + ".labels.json"),
        Path(path).with_name("kinetics_skeleton_label_name.txt"),
    ] + frames


def lifter_path(options: dict) -> Path:
    """The lifter a read with these options uses: the option, $ANIMGAN_LIFTER, the user cache."""
    return Path(options.get("lifter") or os.environ.get(ENV_VAR) or DEFAULT_LIFTER).expanduser()


ADAPTER = register(
    Adapter(
        name="openpose",
        extensions=(".json",),
        read=read_takes,
        sniff=sniff,
        fingerprint=fingerprint,
        companions=companions,
        dependencies=lambda options: [lifter_path(options)],
        size=size,
    )
)
