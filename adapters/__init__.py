"""Source-format adapters (`animgan.adapters`): one module per format, file -> takes.

To add a format, start from `humanml3d.py` (a short, complete adapter: sniff, read, companions,
register) in `adapters/<format>.py`: read the file, hand world positions (metres, Y up) of named
body points (`animgan.core.motion.BODY_POINTS`) to the shared retargeting stage as a `Take`,
raise `AdapterError(path, reason)` for anything unusable, `register(Adapter(...))`, and add the
module's name to `ADAPTER_MODULES` below.  So that the bundled sample corpus covers the format,
write its `write_sample(motion, folder)` in `pipeline/samples/<format>.py` (start from
`pipeline/samples/humanml3d.py`) and add that module to the tuple there
(`animgan.pipeline.samples.WRITER_MODULES`).  The other modules here are helpers the adapters
share (CSV text, marker sets, C3D files, the SMPL body and files, OpenPose files, the lifter, video
frames, BlazePose geometry and pose models), not formats.
"""

import importlib
import warnings

from animgan.adapters.base import Adapter, AdapterError, adapter_for, adapters

# The format modules, in the order files are offered to them: the first whose extension and
# content check accept a file reads it (the three CSV dialects sniff their own header).
ADAPTER_MODULES = ("bvh", "humanml3d", "joint_csv", "mmm", "ntu", "openpose", "optitrack", "smpl", "vicon", "video")

UNAVAILABLE: dict[str, str] = {}  # adapter module -> why it could not be loaded

for _name in ADAPTER_MODULES:
    try:
        importlib.import_module(f"{__name__}.{_name}")
    except ImportError as _e:  # an optional dependency is missing: the other formats still work
        UNAVAILABLE[_name] = str(_e)
        warnings.warn(f"animgan adapter {_name!r} unavailable: {_e}", stacklevel=1)

__all__ = ["ADAPTER_MODULES", "Adapter", "AdapterError", "adapter_for", "adapters"]
