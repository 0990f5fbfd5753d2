"""Kinect v2 / NTU RGB+D 60 & 120 `.skeleton` files: the `ntu` adapter, one module per job.

The text format itself (parse and write) is `animgan.formats.ntu_skeleton`.  Here: `denoise`
makes each bodyID its own track and removes ghost bodies (chairs, reflections, passers-by) with
the rules of SGN / View-Adaptive (microsoft/SGN, data/ntu/get_raw_denoised_data.py), each drop
reported with its rule; `geometry` levels the camera: Kinect camera space is right-handed and
Y-up already (the person's left is -X when they face the sensor, as on the public sample), but
the camera is pitched (18 degrees down on the public sample), so each file is turned about the
camera's X axis until the bodies' standing axis is vertical; facing and floor height are left to
the retargeting stage.  `labels` reads the SsssCcccPpppRrrrAaaa file name, and `adapter` turns a
file into takes and registers the adapter (importing this package does that, once).
"""

from animgan.adapters.ntu.adapter import ADAPTER, MAX_BYTES, parse_source, read, read_takes
from animgan.adapters.ntu.denoise import Body, Dropped, denoise, group_bodies
from animgan.adapters.ntu.geometry import POINT_JOINTS, body_points, camera_to_world, estimate_up
from animgan.adapters.ntu.labels import (
    ACTIONS,
    MUTUAL,
    NAME_RE,
    SAMPLE_SETUP,
    XSUB_TRAIN,
    labels_for,
    missing_skeletons,
)
from animgan.formats.ntu_skeleton import (
    FPS,
    KINECT_JOINTS,
    N_JOINTS,
    K,
    KinectBody,
    NtuFormatError,
    format_skeleton,
    parse,
)

__all__ = [
    "ACTIONS",
    "ADAPTER",
    "FPS",
    "KINECT_JOINTS",
    "MAX_BYTES",
    "MUTUAL",
    "NAME_RE",
    "N_JOINTS",
    "POINT_JOINTS",
    "SAMPLE_SETUP",
    "XSUB_TRAIN",
    "Body",
    "Dropped",
    "K",
    "KinectBody",
    "NtuFormatError",
    "body_points",
    "camera_to_world",
    "denoise",
    "estimate_up",
    "format_skeleton",
    "group_bodies",
    "labels_for",
    "missing_skeletons",
    "parse",
    "parse_source",
    "read",
    "read_takes",
]
