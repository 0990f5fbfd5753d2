"""The sample corpus's format writers (`animgan.pipeline.samples`): one module per format, motion -> files.

The project cannot ship third-party data, so the bundled corpus (`animgan.pipeline.sample_corpus`)
is written here, with the project's own writers: each module's
`write_sample(motion: SampleMotion, folder: Path) -> list[Path]` writes the corpus's motions in
its format, on rigs and layouts that differ from the canonical one (names, channel orders,
units, up axis, extra joints), so the build exercises that format's adapter, and returns the
files it wrote.  What only sample writing needs lives in this room, not in the adapters;
`labels.write_labels` writes the `<file>.labels.json` sidecar the adapters read back.

To cover a new format, add `<format>.py` here with a `write_sample` (named as the format's
adapter module) and add the module to `WRITER_MODULES` below.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from animgan.pipeline.samples import bvh, humanml3d, joint_csv, mmm, ntu, optitrack, smpl, vicon

# The writer modules, by format name: `writers()` and the corpus folders follow this order.
WRITER_MODULES = (bvh, humanml3d, joint_csv, mmm, ntu, optitrack, smpl, vicon)


def writers() -> dict[str, Callable[..., list[Path]]]:
    """format name -> write_sample function, one for each module in WRITER_MODULES."""
    return {m.__name__.rsplit(".", 1)[-1]: m.write_sample for m in WRITER_MODULES}


__all__ = ["WRITER_MODULES", "writers"]
