"""A trained run in memory for the evaluation: samples for a reference clip, the steps of
`generate.generate` (generator, pose codes, root track, `finish_clip`) without writing files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from animgan.core.motion import Clip
from animgan.model.checkpoint import run_embedder
from animgan.model.config import TrainConfig, settled
from animgan.model.generate import finish_clip, load_generator, root_track, run_fps, sample_rotations


class Sampler:
    """A trained run in memory: `sample(ref, n, seed)` -> n (rotations, root) pairs, the steps of
    `generate.generate` without writing files."""

    def __init__(self, run_dir: str | Path, foot_cleanup: bool = True):
        self.run = Path(run_dir)
        self.foot_cleanup = foot_cleanup
        self.g, ck, _ = load_generator(self.run)
        self.cfg = TrainConfig.from_dict(ck["config"])
        self.fps = run_fps(ck)
        self.vocab = list(ck["vocab"])
        self.embedder = run_embedder(self.run, self.cfg)

    def sample(self, ref: Clip, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
        t = ref.n_frames
        codes = (
            self.embedder(ref.rotations).astype(np.float32)
            if self.embedder is not None
            else np.zeros((t, 20), np.float32)
        )
        index = 0  # STC-GAN's generator reads no label (networks.Conditioner)
        if self.cfg.model == "cgan":
            label = getattr(ref.provenance, self.cfg.label_field)
            if label not in self.vocab:  # never another label's class
                raise ValueError(
                    f"{self.run}: reference {ref.seq_id} has {self.cfg.label_field} {label!r}, "
                    "which this run was not trained on"
                )
            index = self.vocab.index(label)
        rot, moved = sample_rotations(self.g, codes, index, n, settled(self.cfg.noise, "noise"), seed, ref.rotations)
        root = root_track(self.cfg.model, ref, t)
        return [finish_clip(rot[i], root + moved[i], self.foot_cleanup, fps=self.fps) for i in range(n)]
