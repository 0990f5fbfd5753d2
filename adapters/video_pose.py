"""BlazePose (MediaPipe Pose) under onnxruntime: detector -> rotated crop -> landmarks -> tracking.

Follows docs/formats.md#blazepose: the detector sees the frame letterboxed to 224 x 224 and
regresses, per SSD anchor, a face box and 4 keypoints (kp0 hip centre, kp1 a full-body scale and
rotation point); a rotated square crop built from those two points goes to the 256 x 256
landmark model, whose outputs 33/34 (the same two points) give the next frame's crop.  Geometry
is in image pixels throughout (x right, y down); the pure numpy functions are the testable part,
`PoseModels` only holds the onnxruntime sessions and `track_people` the per-frame loop.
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
from animgan.core.files import file_version

DETECTOR_SIZE = 224
LANDMARK_SIZE = 256
N_LANDMARKS = 39  # 33 body points + 6 auxiliary (33 hip centre, 34 scale point)
CROP_SCALE = 1.25  # MediaPipe's RectTransformation scale for the pose ROI
NMS_IOU = 0.3  # MediaPipe pose detection: weighted NMS, IoU 0.3


# ------------------------------------------------------------------------------ detector geometry
def ssd_anchors(size: int = DETECTOR_SIZE, strides=(8, 16, 32), per_cell=(2, 2, 6)) -> np.ndarray:
    """Anchor centres (2254, 2), normalised: fixed size 1, offset 0.5, cells row-major and a
    cell's anchors consecutive (MediaPipe's SsdAnchorsCalculator for pose_detection)."""
    out = []
    for stride, k in zip(strides, per_cell):
        n = -(-size // stride)
        yy, xx = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")
        centres = np.stack([xx.ravel(), yy.ravel()], axis=1)
        out.append(np.repeat(centres, k, axis=0))
    return np.concatenate(out)


ANCHORS = ssd_anchors()
ANCHORS.setflags(write=False)


@dataclass(frozen=True)
class Letterbox:
    """How the frame sits in the square detector input: pixel = u * side - pad."""

    side: float  # the square's side in frame pixels (max(w, h))
    pad: tuple[float, float]  # frame pixels of padding left and top

    def to_pixels(self, uv: np.ndarray) -> np.ndarray:
        return np.asarray(uv) * self.side - np.asarray(self.pad)


def letterbox(rgb: np.ndarray, size: int = DETECTOR_SIZE) -> tuple[np.ndarray, Letterbox]:
    """The detector input (1, size, size, 3) float32 in [-1, 1], the frame centred with black bars."""
    import cv2

    h, w = rgb.shape[:2]
    side = max(h, w)
    s = size / side
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    small = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_AREA)
    canvas = np.zeros((size, size, 3), np.uint8)
    ox, oy = (size - nw) // 2, (size - nh) // 2
    canvas[oy : oy + nh, ox : ox + nw] = small
    x = canvas.astype(np.float32)[None] / 127.5 - 1.0
    return x, Letterbox(side=float(side), pad=(ox / s, oy / s))


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -100.0, 100.0)))


def decode_detections(
    raw: np.ndarray,
    logits: np.ndarray,
    threshold: float = 0.5,
    size: int = DETECTOR_SIZE,
    anchors: np.ndarray = ANCHORS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw regressions (2254, 12) and logits (2254,) -> boxes (N, 4: cx, cy, w, h), keypoints
    (N, 4, 2) and scores (N,), normalised to the letterboxed square, scores above `threshold`."""
    raw = np.asarray(raw, np.float64).reshape(-1, 12)
    scores = sigmoid(np.asarray(logits, np.float64).reshape(-1))
    keep = scores > threshold
    r, a = raw[keep] / size, anchors[keep]
    boxes = np.concatenate([r[:, :2] + a, r[:, 2:4]], axis=1)
    kps = r[:, 4:12].reshape(-1, 4, 2) + a[:, None, :]
    return boxes, kps, scores[keep]


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU (N, M) of axis-aligned boxes given as (cx, cy, w, h)."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    lo = np.maximum(a[:, None, :2] - a[:, None, 2:] / 2, b[None, :, :2] - b[None, :, 2:] / 2)
    hi = np.minimum(a[:, None, :2] + a[:, None, 2:] / 2, b[None, :, :2] + b[None, :, 2:] / 2)
    inter = np.prod(np.clip(hi - lo, 0, None), axis=2)
    union = np.prod(a[:, 2:], axis=1)[:, None] + np.prod(b[:, 2:], axis=1)[None, :] - inter
    return inter / np.where(union > 0, union, 1.0)


def weighted_nms(
    boxes: np.ndarray, kps: np.ndarray, scores: np.ndarray, iou: float = NMS_IOU
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MediaPipe's weighted non-maximum suppression: each cluster of boxes overlapping its best
    one by more than `iou` is replaced by the score-weighted mean of its boxes and keypoints
    (score = the best one's).  The loop runs once per person found, not per box."""
    order = np.argsort(-scores)
    boxes, kps, scores = boxes[order], kps[order], scores[order]
    overlap = box_iou(boxes, boxes)
    left = np.ones(len(scores), bool)
    out_b, out_k, out_s = [], [], []
    for i in range(len(scores)):
        if not left[i]:
            continue
        members = left & (overlap[i] > iou)
        members[i] = True
        wgt = scores[members] / scores[members].sum()
        out_b.append(wgt @ boxes[members])
        out_k.append(np.tensordot(wgt, kps[members], axes=1))
        out_s.append(scores[i])
        left &= ~members
    if not out_s:
        return np.zeros((0, 4)), np.zeros((0, 4, 2)), np.zeros(0)
    return np.array(out_b), np.array(out_k), np.array(out_s)


# ------------------------------------------------------------------------------ crop geometry
@dataclass(frozen=True)
class Crop:
    """A rotated square in frame pixels: centre, side and rotation (radians; 0 = person upright,
    positive turns the crop's up towards the frame's +x)."""

    cx: float
    cy: float
    side: float
    angle: float

    @property
    def box(self) -> np.ndarray:
        """Axis-aligned (cx, cy, w, h) of the unrotated square, for IoU association."""
        return np.array([self.cx, self.cy, self.side, self.side])


def crop_from_points(centre: np.ndarray, scale_point: np.ndarray, scale: float = CROP_SCALE) -> Crop:
    """The landmark crop from the hip centre and the scale/rotation point (pixels)."""
    c, s = np.asarray(centre, float), np.asarray(scale_point, float)
    side = 2.0 * float(np.hypot(*(s - c))) * scale
    angle = np.pi / 2 - np.arctan2(-(s[1] - c[1]), s[0] - c[0])
    angle = (angle + np.pi) % (2 * np.pi) - np.pi
    return Crop(float(c[0]), float(c[1]), side, float(angle))


def _rotation(angle: float) -> np.ndarray:
    ca, sa = np.cos(angle), np.sin(angle)
    return np.array([[ca, -sa], [sa, ca]])


def crop_matrix(crop: Crop, size: int = LANDMARK_SIZE) -> np.ndarray:
    """Affine (2, 3) taking frame pixels to crop pixels: crop = A (p - c) + size/2."""
    a = (size / max(crop.side, 1e-6)) * _rotation(crop.angle).T
    c = np.array([crop.cx, crop.cy])
    return np.concatenate([a, (size / 2 - a @ c)[:, None]], axis=1)


def crop_to_frame(pts: np.ndarray, crop: Crop, size: int = LANDMARK_SIZE) -> np.ndarray:
    """Crop pixels (..., 2) back to frame pixels: the inverse of `crop_matrix`."""
    r = _rotation(crop.angle) * (crop.side / size)
    return (np.asarray(pts, float) - size / 2) @ r.T + np.array([crop.cx, crop.cy])


def warp_crop(rgb: np.ndarray, crop: Crop, size: int = LANDMARK_SIZE) -> np.ndarray:
    """The landmark input (1, size, size, 3) float32 in [0, 1]; outside the frame is black."""
    import cv2

    patch = cv2.warpAffine(
        rgb,
        crop_matrix(crop, size),
        (size, size),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0, 0, 0),
    )
    return patch.astype(np.float32)[None] / 255.0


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
