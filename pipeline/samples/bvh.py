"""The sample corpus's BVH files: each motion on one of `animgan.adapters.bvh.SAMPLE_RIGS`, rig
variants whose names, channel orders, units and up axes the BVH adapter must detect."""

from __future__ import annotations

from pathlib import Path

from animgan.adapters.bvh import SAMPLE_RIGS, rig_bvh
from animgan.formats.bvh import write
from animgan.pipeline.samples.labels import write_labels


def write_sample(motion, folder: Path) -> list[Path]:
    """Sample-corpus writer: each motion on one rig variant, cycling through SAMPLE_RIGS."""
    rigs = list(SAMPLE_RIGS)
    rig = rigs[sum(map(ord, motion.name)) % len(rigs)]
    path = Path(folder) / f"{motion.name}.bvh"
    write(path, rig_bvh(motion.rotations, motion.root_position, motion.fps, rig))
    sidecar = write_labels(path, motion, rig)
    return [path, sidecar]
