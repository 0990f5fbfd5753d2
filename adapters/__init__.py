"""Source-format adapters: one module per format, each registering itself on import.

To add a format, start from `humanml3d.py` (a short, complete adapter: sniff, read, companions,
register, write_sample) in `adapters/<format>.py`: read the file, hand
world positions (metres, Y up) of named body points (`animgan.ops.retarget.BODY_POINTS`) to the
shared retargeting stage as a `Take`, raise `AdapterError(path, reason)` for anything unusable,
`register(Adapter(...))`, and give the module a `write_sample(motion, folder)` so the bundled
sample corpus covers the format.  Every module in this package is imported here, so a new file
is picked up without touching any other file.
"""
import importlib
import pkgutil
import warnings

from animgan.adapters.base import Adapter, AdapterError, adapter_for, adapters

UNAVAILABLE: dict[str, str] = {}   # adapter module -> why it could not be loaded

for _m in pkgutil.iter_modules(__path__):
    if _m.name == "base":
        continue
    try:
        importlib.import_module(f"{__name__}.{_m.name}")
    except ImportError as _e:  # an optional dependency is missing: the other formats still work
        UNAVAILABLE[_m.name] = str(_e)
        warnings.warn(f"animgan adapter {_m.name!r} unavailable: {_e}", stacklevel=1)

__all__ = ["Adapter", "AdapterError", "adapter_for", "adapters"]
