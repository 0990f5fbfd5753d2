"""BlazePose (MediaPipe Pose) under onnxruntime: detector -> rotated crop -> landmarks -> tracking.

Follows docs/formats.md#blazepose: the detector sees the frame letterboxed to 224 x 224 and
regresses, per SSD anchor, a face box and 4 keypoints (kp0 hip centre, kp1 a full-body scale and
rotation point); a rotated square crop built from those two points goes to the 256 x 256
landmark model, whose outputs 33/34 (the same two points) give the next frame's crop.  Geometry
is in image pixels throughout (x right, y down); the pure numpy geometry, the testable part, is
`animgan.adapters.blazepose_geometry`; `PoseModels` only holds the onnxruntime sessions and
`track_people` the per-frame loop.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from animgan.adapters import video_models as vm
from animgan.adapters.base import AdapterError
from animgan.adapters.blazepose_geometry import (
    DETECTOR_SIZE,
    LANDMARK_SIZE,
    Crop,
    box_iou,
    crop_from_points,
    crop_to_frame,
    decode_detections,
    letterbox,
    sigmoid,
    warp_crop,
    weighted_nms,
)
from animgan.core.files import file_version

N_LANDMARKS = 39  # 33 body points + 6 auxiliary (33 hip centre, 34 scale point)


# ------------------------------------------------------------------------------ sessions
@functools.lru_cache(maxsize=8)
def _session(path: str, version: tuple[int, ...], threads: int):
    """One InferenceSession per model file and thread count for the whole process (its
    file_version in the key, so a replaced file is checked and loaded again)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own exception types for bad files
        raise AdapterError(path, f"not a loadable ONNX model: {type(e).__name__}: {str(e)[:200]}") from None


@functools.lru_cache(maxsize=16)
def _verified(path: str, version: tuple[int, ...]) -> str:
    got = vm.sha256_of(path)
    ok = vm.trusted_sha256(Path(path))
    if got not in ok:
        raise AdapterError(
            path,
            f"sha256 {got[:16]}... is not that of {Path(path).name} (expected "
            f"{' or '.join(sorted(s[:16] + '...' for s in ok)) or 'a known model'}); "
            f"replace it with `{vm.FETCH_COMMAND}`",
        )
    return got


def load_session(path: Path, threads: int = 2):
    """The checked, cached session for a model file: sha256 first, then onnxruntime."""
    st = path.stat()
    _verified(str(path), file_version(st))
    return _session(str(path), file_version(st), int(threads))


def resolve_model(name: str, models_dir: str | os.PathLike | None = None) -> Path:
    p = vm.find_model(name, models_dir)
    if p is None:
        raise AdapterError(name, vm.missing_message(name, models_dir))
    return p


# ------------------------------------------------------------------------------ model calls
@dataclass
class Landmarks:
    """One landmark-model result mapped back to the frame."""

    xy: np.ndarray  # (39, 2) frame pixels
    z: np.ndarray  # (39,) relative depth, crop-pixel scale
    visibility: np.ndarray  # (39,) probability
    presence: np.ndarray  # (39,) probability
    world: np.ndarray  # (39, 3) metres, hip-centred, x right, y down, z away from camera
    score: float  # pose-present probability
    crop: Crop


def decode_landmarks(
    raw: np.ndarray, present: float, world: np.ndarray, crop: Crop, size: int = LANDMARK_SIZE
) -> Landmarks:
    lm = np.asarray(raw, np.float64).reshape(N_LANDMARKS, 5)
    return Landmarks(
        xy=crop_to_frame(lm[:, :2], crop, size),
        z=lm[:, 2],
        visibility=sigmoid(lm[:, 3]),
        presence=sigmoid(lm[:, 4]),
        world=np.asarray(world, np.float64).reshape(N_LANDMARKS, 3),
        score=float(np.asarray(present).reshape(-1)[0]),
        crop=crop,
    )


class PoseModels:
    """The detector and one landmark model, as cached onnxruntime sessions."""

    def __init__(self, models_dir: str | os.PathLike | None = None, landmark_model: str = "lite", threads: int = 2):
        if landmark_model not in vm.LANDMARK:
            raise ValueError(f"landmark_model must be one of {sorted(vm.LANDMARK)}, not {landmark_model!r}")
        self.detector_path = resolve_model(vm.DETECTOR, models_dir)
        self.landmark_path = resolve_model(vm.LANDMARK[landmark_model], models_dir)
        self.landmark_model = landmark_model
        self.detector = load_session(self.detector_path, threads)
        self.landmark = load_session(self.landmark_path, threads)
        self._check_io()
        self.calls = {"detector": 0, "landmark": 0}

    def _check_io(self) -> None:
        """Refuse a loadable ONNX file that is not the expected network (wrong shapes)."""
        for sess, path, inp, outs in (
            (self.detector, self.detector_path, DETECTOR_SIZE, [[1, 2254, 12], [1, 2254, 1]]),
            (self.landmark, self.landmark_path, LANDMARK_SIZE, [[1, 195], [1, 1]]),
        ):
            i = sess.get_inputs()
            o = [list(x.shape) for x in sess.get_outputs()]
            if len(i) != 1 or list(i[0].shape) != [1, inp, inp, 3] or o[:2] != outs:
                raise AdapterError(
                    path, f"model inputs/outputs {[list(x.shape) for x in i]} -> {o} are not BlazePose's"
                )

    def detect(self, rgb: np.ndarray, threshold: float = 0.5) -> list[tuple[Crop, float]]:
        """People in a frame: (crop for the landmark model, detector score), best first."""
        x, lb = letterbox(rgb)
        raw, logits = self.detector.run(["Identity", "Identity_1"], {"input_1": x})
        self.calls["detector"] += 1
        boxes, kps, scores = decode_detections(raw[0], logits[0], threshold)
        boxes, kps, scores = weighted_nms(boxes, kps, scores)
        pix = lb.to_pixels(kps)
        return [(crop_from_points(k[0], k[1]), float(s)) for k, s in zip(pix, scores)]

    def landmarks(self, rgb: np.ndarray, crop: Crop) -> Landmarks:
        raw, present, world = self.landmark.run(
            ["Identity", "Identity_1", "Identity_4"], {"input_1": warp_crop(rgb, crop)}
        )
        self.calls["landmark"] += 1
        return decode_landmarks(raw[0], present, world[0], crop)


# ------------------------------------------------------------------------------ tracking
@dataclass
class Track:
    """One person over the sampled frames: the landmark result per frame index (None = lost)."""

    id: int
    start: int
    results: list[Landmarks | None] = field(default_factory=list)
    crop: Crop | None = None  # where to look in the next frame (None: needs the detector)
    last_crop: Crop | None = None  # last good crop, for re-association after a loss
    last_seen: float = 0.0
    closed: bool = False

    @property
    def n_good(self) -> int:
        return sum(r is not None for r in self.results)


def _track_box(tr: Track) -> np.ndarray:
    crop = tr.crop if tr.crop else tr.last_crop
    if crop is None:  # never: a track starts with its detection's crop as its last crop
        raise ValueError(f"track {tr.id} has no crop to match detections against")
    return crop.box


def associate(track_boxes: np.ndarray, det_boxes: np.ndarray, min_iou: float = 0.3) -> list[tuple[int, int]]:
    """Greedy one-to-one matching of tracks to detections by IoU (highest first)."""
    if len(track_boxes) == 0 or len(det_boxes) == 0:
        return []
    iou = box_iou(track_boxes, det_boxes)
    pairs: list[tuple[int, int]] = []
    while True:
        t, d = np.unravel_index(np.argmax(iou), iou.shape)
        if iou[t, d] < min_iou:
            return pairs
        pairs.append((int(t), int(d)))
        iou[t, :] = -1
        iou[:, d] = -1


def track_people(
    frames: Iterable[tuple[float, np.ndarray]],
    models: PoseModels,
    *,
    max_people: int = 4,
    detect_every: int = 5,
    min_pose_score: float = 0.5,
    max_gap_s: float = 1.0,
    duplicate_iou: float = 0.5,
) -> tuple[list[float], list[Track]]:
    """Run detector + landmarks over (time, RGB frame) pairs and keep one track per person.

    The detector runs on the first frame, whenever a track is lost (pose-present under
    `min_pose_score`) and, when more than one person is allowed, every `detect_every` frames to
    pick up people who walk in; detections are matched to tracks by IoU of their crops.  A track
    unseen for longer than `max_gap_s` is closed (a later detection of that person starts a new
    track, so a long gap becomes two takes).  Two tracks that collapse onto the same person keep
    the older one."""
    times: list[float] = []
    tracks: list[Track] = []
    for k, (t, rgb) in enumerate(frames):
        times.append(t)
        live = [tr for tr in tracks if not tr.closed]
        need = not live or any(tr.crop is None for tr in live) or (max_people > 1 and k % max(1, detect_every) == 0)
        if need:
            dets = models.detect(rgb)
            boxes = np.array([_track_box(tr) for tr in live]).reshape(-1, 4)
            pairs = associate(boxes, np.array([d[0].box for d in dets]).reshape(-1, 4))
            for ti, di in pairs:
                if live[ti].crop is None:
                    live[ti].crop = dets[di][0]
            used = {di for _, di in pairs}
            for di, (crop, _) in enumerate(dets):
                if di not in used and len(live) < max_people:
                    tr = Track(id=len(tracks), start=k, results=[], crop=crop, last_crop=crop, last_seen=t)
                    tracks.append(tr)
                    live.append(tr)
        for tr in live:
            res = models.landmarks(rgb, tr.crop) if tr.crop is not None else None
            if res is not None and res.score >= min_pose_score:
                tr.results.append(res)
                tr.last_crop = res.crop
                tr.crop = crop_from_points(res.xy[33], res.xy[34])
                tr.last_seen = t
            else:
                tr.results.append(None)
                tr.crop = None
        _drop_duplicates(live, duplicate_iou)
        for tr in live:
            if t - tr.last_seen > max_gap_s:
                tr.closed = True
    return times, tracks


def _drop_duplicates(live: list[Track], min_iou: float) -> None:
    """Tracks whose next crops overlap by more than `min_iou` follow one person: the younger
    loses this frame's result and is closed."""
    active = [tr for tr in live if tr.crop is not None]
    if len(active) < 2:
        return
    boxes = np.array([tr.crop.box for tr in active if tr.crop is not None])  # all of active
    iou = box_iou(boxes, boxes)
    for i in range(len(active)):
        for j in range(i + 1, len(active)):
            if iou[i, j] > min_iou and not active[i].closed and not active[j].closed:
                young = active[j] if active[j].id > active[i].id else active[i]
                young.results[-1] = None
                young.crop = None
                young.closed = True


def stack_track(track: Track) -> dict[str, np.ndarray]:
    """A track's results as arrays over the sampled frames [start, start + len): NaN where lost."""
    n = len(track.results)
    out = {
        "xy": np.full((n, N_LANDMARKS, 2), np.nan),
        "world": np.full((n, N_LANDMARKS, 3), np.nan),
        "visibility": np.zeros((n, N_LANDMARKS)),
        "presence": np.zeros((n, N_LANDMARKS)),
        "score": np.zeros(n),
        "frame": np.arange(track.start, track.start + n),
    }
    for i, r in enumerate(track.results):
        if r is not None:
            out["xy"][i], out["world"][i] = r.xy, r.world
            out["visibility"][i], out["presence"][i], out["score"][i] = r.visibility, r.presence, r.score
    return out
