"""Plain typed records passed between adapters, the retargeting stage and the shard writer."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # only in annotations: `animgan build` reads the split names before numpy is loaded
    import numpy as np

# The splits and their cumulative shares (80/10/10): the `split` column's values.
SPLIT_SHARES = (("train", 0.8), ("val", 0.9), ("test", 1.0))


@dataclass
class Provenance:
    """Where a take came from and what is known about it."""

    source: str  # adapter name, e.g. "bvh"
    dataset: str  # e.g. "bandai-namco-1", "cmu", or the folder name
    source_path: str
    source_sha256: str
    label: str | None = None
    style: str | None = None
    subject: str | None = None
    text: list[str] = field(default_factory=list)
    tags: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)
    track: int = 0  # person index within the source file
    group_id: str | None = None  # shared by the people of one interaction


# The body points a Take may carry: world positions (metres, Y up) of these anatomical points.
# REQUIRED must be present; the OPTIONAL ones refine the result when the source has them.
POINT_DEFINITIONS: dict[str, str] = {
    "Hips": "the pelvis centre, midway between the two hip joint centres (or the source's root/pelvis joint)",
    "Neck": "the base of the neck: the top of the thoracic spine, between the shoulders (C7 level)",
    "Head": "the head-neck joint: the top of the cervical spine, at the base of the skull",
    "LeftArm": "the left shoulder (glenohumeral) joint centre",
    "LeftForeArm": "the left elbow joint centre",
    "LeftHand": "the left wrist joint centre",
    "RightArm": "the right shoulder (glenohumeral) joint centre",
    "RightForeArm": "the right elbow joint centre",
    "RightHand": "the right wrist joint centre",
    "LeftUpLeg": "the left hip joint centre (femoral head)",
    "LeftLeg": "the left knee joint centre",
    "LeftFoot": "the left ankle joint centre",
    "RightUpLeg": "the right hip joint centre (femoral head)",
    "RightLeg": "the right knee joint centre",
    "RightFoot": "the right ankle joint centre",
    "Spine": "the lower spine (lumbar); else placed along Hips -> Neck",
    "Chest": "the upper spine (thoracic, mid-chest height); else placed along Hips -> Neck",
    "LeftShoulder": "the left clavicle's sternal end; else the neck base",
    "RightShoulder": "the right clavicle's sternal end; else the neck base",
    "LeftToeBase": "the ball of the left foot (the metatarsophalangeal joints)",
    "RightToeBase": "the ball of the right foot (the metatarsophalangeal joints)",
    "LeftToeEnd": "the tip of the left toes",
    "RightToeEnd": "the tip of the right toes",
    "HeadTop": "the top of the head (vertex), above the Head point",
    "LeftHandEnd": "the left hand's end: the middle of the fingers or the knuckles, along the hand",
    "RightHandEnd": "the right hand's end: the middle of the fingers or the knuckles, along the hand",
    "HeadFront": "any point in front of the face (the nose, the forehead): gives the head's yaw",
    "LeftHandUp": "a point off the back of the left hand (out of the palm's plane): gives the hand's roll",
    "RightHandUp": "a point off the back of the right hand (out of the palm's plane): gives the hand's roll",
}
REQUIRED = (
    "Hips",
    "Neck",
    "Head",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
)
OPTIONAL = tuple(n for n in POINT_DEFINITIONS if n not in REQUIRED)
BODY_POINTS = REQUIRED + OPTIONAL


@dataclass
class Take:
    """What an adapter hands to the retargeting stage.

    `points` are world positions in metres, Y up, of named body points (BODY_POINTS, defined in
    POINT_DEFINITIONS above), each (T, 3), NaN where not observed.  `times` are the
    frame times in seconds (need not be uniform).  `foot_pitch` is how far (radians) the
    source's ankle -> ball of the foot points below horizontal when the foot stands flat, where
    the source knows it (a rig's standing rest pose); None lets retargeting estimate it from
    the take (`ops.retarget.flat_foot_pitch`)."""

    points: dict[str, np.ndarray]
    times: np.ndarray
    source_fps: float
    provenance: Provenance
    warnings: list[str] = field(default_factory=list)
    foot_pitch: float | None = None


@dataclass
class Clip:
    """A canonical clip: 5 fps, at most 300 frames, normalised to start at the origin facing +Z."""

    seq_id: str
    rotations: np.ndarray  # (T, 21, 4) float32, local unit quaternions (w, x, y, z)
    root_position: np.ndarray  # (T, 3) float32, metres
    start_time: float  # seconds into the source take
    clip_index: int
    n_clips_in_take: int
    source_fps: float
    provenance: Provenance
    fps: float = 5.0
    kind: str = "real"
    derived_from: list[str] = field(default_factory=list)  # seq_ids this clip was made from
    operator: str | None = None
    split: str = "train"

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])
