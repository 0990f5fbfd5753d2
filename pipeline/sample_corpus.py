"""The bundled default corpus: labelled procedural motions written in every format animgan reads.

The project cannot ship third-party data, so `make dataset` builds from files this module writes
with the project's own writers.  Each motion is a canonical clip at a source rate (24-120 Hz);
each format writer turns it into files of that format, on rigs that differ from the canonical
one (names, channel orders, units, up axis, extra joints) so the build exercises the adapters.

The format writers live in `animgan.pipeline.samples`, one module per format, each with a
`write_sample(motion: SampleMotion, folder: Path) -> list[Path]` function (`samples.writers()`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from animgan.core import skeleton as sk
from animgan.ops import kinematics
from animgan.ops import quaternion as quat


@dataclass
class SampleMotion:
    """A procedural motion on the canonical skeleton (source rate, not yet 5 fps)."""

    name: str  # file stem, unique in the corpus
    label: str  # action
    style: str
    subject: str
    fps: float
    rotations: np.ndarray  # (T, 21, 4) local quaternions (w, x, y, z)
    root_position: np.ndarray  # (T, 3) metres, Y up

    @property
    def times(self) -> np.ndarray:
        return np.arange(len(self.rotations)) / self.fps

    def joint_positions(self, with_end_sites: bool = False) -> np.ndarray:
        return kinematics.forward_kinematics(self.rotations, self.root_position, with_end_sites)

    def points(self) -> dict[str, np.ndarray]:
        """World positions of the canonical joints and end sites, by body-point name."""
        p = self.joint_positions(with_end_sites=True)
        out = {n: p[:, i] for i, n in enumerate(sk.JOINTS)}
        for k, j in enumerate(sk.END_SITES):
            out[sk.END_SITE_NAMES[sk.JOINTS[j]]] = p[:, sk.N_JOINTS + k]
        return out


ACTIONS = ("walk", "run", "wave", "jump", "squat", "turn")
STYLES = {"neutral": 1.0, "energetic": 1.35, "tired": 0.7}


def _euler(T, **joints) -> np.ndarray:
    """Local rotations from per-joint (x, y, z) angle tracks in degrees (intrinsic XYZ)."""
    e = np.zeros((T, sk.N_JOINTS, 3))
    for name, xyz in joints.items():
        for k, v in enumerate(xyz):
            e[:, sk.INDEX[name], k] = v
    return (
        Rotation.from_euler("XYZ", e.reshape(-1, 3), degrees=True).as_quat(scalar_first=True).reshape(T, sk.N_JOINTS, 4)
    )


def make_motion(
    action: str, style: str, fps: float, seconds: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Canonical (rotations, root) for a procedural action.  Angles are anatomical: flexion of the
    hip/shoulder about X, knee about +X (shin backwards), elbow about the arm's hinge."""
    T = max(2, int(round(seconds * fps)))
    t = np.arange(T) / fps
    a = STYLES[style] * rng.uniform(0.9, 1.1)
    f = {"walk": 1.0, "run": 1.5, "wave": 1.2, "jump": 0.7, "squat": 0.5, "turn": 0.4}[action] * a
    ph = 2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)
    s, c = np.sin(ph), np.cos(ph)
    z = np.zeros(T)
    arms_down = 75.0  # from the T-pose to the sides
    root = np.zeros((T, 3))
    root[:, 1] = sk.rest_positions()[0, 1]
    if action in ("walk", "run"):
        amp = 25 * a if action == "walk" else 40 * a
        knee = lambda x: np.clip(x, 0, None)  # noqa: E731
        rot = _euler(
            T,
            LeftUpLeg=(-amp * s, z, z),
            RightUpLeg=(amp * s, z, z),
            LeftLeg=(knee(amp * 1.6 * c), z, z),
            RightLeg=(knee(-amp * 1.6 * c), z, z),
            LeftArm=(z, z, -arms_down + 0 * s),
            RightArm=(z, z, arms_down + 0 * s),
            LeftForeArm=(z, -20 - 10 * s, z),
            RightForeArm=(z, 20 - 10 * s, z),
            LeftShoulder=(z, 0.5 * amp * s, z),
            RightShoulder=(z, 0.5 * amp * s, z),
            Spine=(5 * a + 2 * c, 3 * s, z),
            Hips=(z, 6 * s, z),
        )
        speed = (1.2 if action == "walk" else 3.0) * a
        root[:, 2] = speed * t
        root[:, 1] += 0.02 * a * np.abs(s) - 0.02
    elif action == "wave":
        rot = _euler(
            T,
            LeftArm=(z, z, -arms_down + z),
            RightArm=(z, -20 + z, -10 + 5 * s),
            RightForeArm=(z, 60 + 30 * s * a, z),
            LeftForeArm=(z, -10 + z, z),
            Head=(z, 10 * s, z),
            Spine=(z, z, 3 * s),
        )
    elif action == "jump":
        crouch = np.clip(np.sin(ph), 0, None) ** 2
        air = np.clip(-np.sin(ph), 0, None)
        rot = _euler(
            T,
            LeftUpLeg=(-70 * crouch, z, z),
            RightUpLeg=(-70 * crouch, z, z),
            LeftLeg=(110 * crouch, z, z),
            RightLeg=(110 * crouch, z, z),
            LeftFoot=(-40 * crouch, z, z),
            RightFoot=(-40 * crouch, z, z),
            Spine=(30 * crouch, z, z),
            LeftArm=(z, 40 * air, -arms_down + 120 * air),
            RightArm=(z, -40 * air, arms_down - 120 * air),
        )
        root[:, 1] += -0.25 * crouch + 0.35 * a * air
    elif action == "squat":
        d = 0.5 - 0.5 * c
        rot = _euler(
            T,
            LeftUpLeg=(-90 * d, z, z),
            RightUpLeg=(-90 * d, z, z),
            LeftLeg=(120 * d, z, z),
            RightLeg=(120 * d, z, z),
            LeftFoot=(-30 * d, z, z),
            RightFoot=(-30 * d, z, z),
            Spine=(25 * d, z, z),
            LeftArm=(z, 80 * d, -arms_down + 75 * d),
            RightArm=(z, -80 * d, arms_down - 75 * d),
        )
        root[:, 1] -= 0.38 * d
    elif action == "turn":
        rot = _euler(
            T,
            LeftArm=(z, z, -arms_down + z),
            RightArm=(z, z, arms_down + z),
            LeftUpLeg=(-10 * np.clip(s, 0, None), z, z),
            RightUpLeg=(-10 * np.clip(-s, 0, None), z, z),
            Head=(z, 20 * s, z),
        )
        heading = 90 * a * t
        hips = Rotation.from_euler("Y", heading[:, None], degrees=True).as_quat(scalar_first=True)
        rot[:, 0] = quat.multiply(hips, rot[:, 0])
    else:
        raise ValueError(action)
    # some individuality: a small constant offset per joint
    jitter = Rotation.from_rotvec(rng.normal(0, 0.03, (sk.N_JOINTS, 3))).as_quat(scalar_first=True)
    rot = quat.multiply(rot, jitter[None])
    rot = quat.make_continuous(quat.normalize(rot))
    # stand on the ground
    p = kinematics.forward_kinematics(rot, root, with_end_sites=True)
    root[:, 1] -= (
        p[:, list(sk.FOOT_JOINTS), 1].min(axis=1).min() if action != "jump" else p[0, list(sk.FOOT_JOINTS), 1].min()
    )
    return rot, root


def motions(seed: int = 0, per_action: int = 3) -> list[SampleMotion]:
    """The corpus's motions: every action in several styles, subjects and source rates."""
    rng = np.random.default_rng(seed)
    rates = (24.0, 30.0, 60.0, 120.0, 29.97, 100.0)
    out = []
    k = 0
    for action in ACTIONS:
        for i in range(per_action):
            style = list(STYLES)[i % len(STYLES)]
            fps = rates[k % len(rates)]
            seconds = float(rng.uniform(6, 14)) if k % 7 else 75.0  # one long take: split into clips
            rot, root = make_motion(action, style, fps, seconds, rng)
            out.append(
                SampleMotion(
                    name=f"{action}_{style}_{i:02d}",
                    label=action,
                    style=style,
                    subject=f"synthetic{k + 1:02d}",
                    fps=fps,  # one performer a take
                    rotations=rot,
                    root_position=root,
                )
            )
            k += 1
    return out


def write_corpus(out: Path, seed: int = 0, formats: list[str] | None = None) -> list[Path]:
    """Write the sample corpus under `out/<format>/`; returns the files written."""
    from animgan.pipeline.samples import writers  # they import every adapter: only when writing

    out = Path(out)
    files: list[Path] = []
    ms = motions(seed)
    for name, fn in sorted(writers().items()):
        if formats and name not in formats:
            continue
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        for m in ms:
            files += fn(m, folder)
    return files
