"""The `<file>.labels.json` sidecar every sample writer leaves beside a data file it writes."""

from __future__ import annotations

import json
from pathlib import Path

from animgan.core.files import atomic_write_text

DATASET = "animgan-sample"  # the data set the adapters' labels name for sample files


def write_labels(path: Path, motion, rig: str) -> Path:
    """Write the labels sidecar of the sample file `path` (`<stem>.labels.json`): the take,
    label, style and subject of `motion` and the rig it was written on; returns the sidecar."""
    side = Path(path).with_suffix(".labels.json")
    atomic_write_text(
        side,
        json.dumps(
            {
                "dataset": DATASET,
                "take": motion.name,
                "label": motion.label,
                "style": motion.style,
                "subject": motion.subject,
                "rig": rig,
            }
        ),
    )
    return side
