"""Length units of motion files, in metres per unit, and the guess animgan makes when a file does
not say its unit: the unit in which the file's leg is an adult's."""

from __future__ import annotations

import numpy as np

LENGTH_UNITS = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}
# BVH rigs may also be in the CMU ASF unit (1/0.45 inch) that the cgspeed BVH conversion keeps
RIG_UNITS = {**LENGTH_UNITS, "cmu": 0.0254 / 0.45}
TYPICAL_LEG_M = 0.86  # hip-to-ankle of an adult (0.49 H at H = 1.75 m)


def detect_unit(leg_file_units: float, units: dict[str, float] = LENGTH_UNITS) -> str:
    """The unit of `units` in which a leg of this many file units is an adult's leg."""
    return min(units, key=lambda u: abs(np.log(leg_file_units * units[u] / TYPICAL_LEG_M)))
