"""KIT Motion-Language / MMM motions (`*_mmm.xml`): the adapter package, reference-model forward
kinematics and body points for retargeting (the sample corpus's MMM 1.x writer, with its inverse
kinematics, is `animgan.pipeline.samples.mmm`).

Its rooms: the file format (hardened XML, the 1.x and 2.x layouts) is `animgan.formats.mmm_xml`,
the model's forward kinematics `animgan.ops.mmm_kinematics`; here `source` reads a file with
adapter errors, `model` is the reference model, `sidecars` the annotations and metadata beside a
motion, and `adapter` the body points, `read_takes` and the registration (importing this package
registers the adapter once).

The body model is the MMM reference model (`mmm_model.json`, generated once from the Simox file
`mmm_reference_model.xml` by `build_model`; the adapter never reads the model XML at run time).

Conventions, as one-line rules (the measurements on KIT-ML motion 00001 that fixed them:
docs/research-log.md#mmm-conventions; the model's segment lengths: docs/formats.md#mmm-segment-lengths;
`tests/test_mmm.py` re-checks the main ones):

* Reference height: the model's mm values are for a body 1 m tall; offsets are scaled by Height / 1 m.
* Segment lengths: a prismatic `*segment_joint`'s offset is `translationdirection x limits hi`; where
  its `<Transform>` disagrees (BP, BT, BLN, LS) that value is kept only as `transform_offset_mm`.
* Root: RootPosition is the pelvis centre between the hip joints, in mm; RootRotation (roll, pitch,
  yaw) in radians composes as R = Rz(yaw) Ry(pitch) Rx(roll) (Simox rpy).
* Axes: MMM is +z up, forward +y, the left side at -x; canonical = (-x, z, y) of MMM, in metres.
* Joint angles are radians about the model's axes, chained in the order of the model's Child links
  (e.g. LSx -> LSz -> LSy); frame times are the Timestep values, source_fps = 1 / median(diff).
* Hands: at the zero pose the palms face the thighs, so the back of the hand, the `HandUp`
  direction handed to retargeting, is lateral (-x on the left).
"""

from animgan.adapters.mmm.adapter import (
    ADAPTER,
    DEFAULT_HEIGHT_M,
    HAND_BACK,
    HAND_UP_M,
    MMM_TO_CANONICAL,
    SAMPLE_FPS,
    SAMPLE_META_KEY,
    body_points,
    read_takes,
    sniff,
)
from animgan.adapters.mmm.model import (
    BODY_NODES,
    EYE_NODES,
    HAND_FRAME,
    MODEL_JSON,
    SOLE_NODES,
    build_model,
    load_model,
    model_json_text,
    write_model_json,
)
from animgan.adapters.mmm.sidecars import MAX_SIDECAR_BYTES, sidecar_files, sidecars
from animgan.adapters.mmm.source import parse_source, parse_xml, parse_xml_bytes, read
from animgan.formats.mmm_xml import MAX_XML_BYTES, MmmFormatError, MmmMotion, MmmXmlError, parse_motion
from animgan.ops.mmm_kinematics import Model, axis_rotation, forward_kinematics, root_matrix

__all__ = [
    "ADAPTER",
    "BODY_NODES",
    "DEFAULT_HEIGHT_M",
    "EYE_NODES",
    "HAND_BACK",
    "HAND_FRAME",
    "HAND_UP_M",
    "MAX_SIDECAR_BYTES",
    "MAX_XML_BYTES",
    "MMM_TO_CANONICAL",
    "MODEL_JSON",
    "SAMPLE_FPS",
    "SAMPLE_META_KEY",
    "SOLE_NODES",
    "MmmFormatError",
    "MmmMotion",
    "MmmXmlError",
    "Model",
    "axis_rotation",
    "body_points",
    "build_model",
    "forward_kinematics",
    "load_model",
    "model_json_text",
    "parse_motion",
    "parse_source",
    "parse_xml",
    "parse_xml_bytes",
    "read",
    "read_takes",
    "root_matrix",
    "sidecar_files",
    "sidecars",
    "sniff",
    "write_model_json",
]
