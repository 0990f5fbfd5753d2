"""The sample corpus's HumanML3D files: the second motion of each action as `new_joints/<id>.npy`
(22 SMPL body joints at 20 fps) with a caption file in `texts/`, read by
`animgan.adapters.humanml3d`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from animgan.adapters.humanml3d import FPS, JOINTS, POINT_JOINTS
from animgan.core.files import atomic_open, atomic_write_text
from animgan.ops.retarget import along_chain
from animgan.pipeline.samples.labels import write_labels

SAMPLE_TAKE = "_01"
# each HumanML3D joint at the canonical point the adapter reads it as (the spine is blended below)
_CANONICAL = {j: bp for bp, j in POINT_JOINTS.items()}


def sample_joints(motion) -> np.ndarray:
    """A sample motion as HumanML3D joints: (T', 22, 3) float32 at 20 fps."""
    pts = motion.points()
    t = motion.times
    new_t = np.arange(0.0, t[-1] + 1e-9, 1.0 / FPS)
    spine = [pts["Hips"], pts["Spine"], pts["Chest"], pts["Neck"]]
    named = dict(
        {j: pts[c] for j, c in _CANONICAL.items()},
        spine1=pts["Spine"],
        spine2=along_chain(spine[1:3], 0.5),
        spine3=pts["Chest"],
    )
    xyz = np.stack([named[j] for j in JOINTS], axis=1)  # (T, 22, 3)
    flat = xyz.reshape(len(t), -1)
    out = np.stack([np.interp(new_t, t, flat[:, k]) for k in range(flat.shape[1])], axis=1)
    return out.reshape(len(new_t), 22, 3).astype(np.float32)


def write_sample(motion, folder: Path) -> list[Path]:
    """Sample-corpus writer: the second motion of each action in HumanML3D's layout, with a
    caption file and animgan's labels sidecar."""
    if not motion.name.endswith(SAMPLE_TAKE):
        return []
    joints_dir, texts_dir = Path(folder) / "new_joints", Path(folder) / "texts"
    joints_dir.mkdir(parents=True, exist_ok=True)
    texts_dir.mkdir(parents=True, exist_ok=True)
    path = joints_dir / f"{motion.name}.npy"
    with atomic_open(path) as f:
        np.save(f, sample_joints(motion), allow_pickle=False)
    words = f"a person does a {motion.style} {motion.label}"
    text = texts_dir / f"{motion.name}.txt"
    atomic_write_text(
        text,
        f"{words}#{'/'.join(words.split())}#0.0#0.0\n"
        f"someone performs {motion.label}#someone/performs/{motion.label}#0.0#0.0\n",
    )
    side = write_labels(path, motion, "humanml3d-smpl22")
    return [path, text, side]
