"""BlazePose image geometry, as pure functions: SSD anchors, detections and weighted NMS, letterbox, rotated crops.

Follows docs/formats.md#blazepose-decoding.  Geometry is in image pixels throughout (x right, y
down); OpenCV does only the two image warps (`letterbox`, `warp_crop`).  Used by
`animgan.adapters.video_pose`, which runs the models.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DETECTOR_SIZE = 224
LANDMARK_SIZE = 256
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
