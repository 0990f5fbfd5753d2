"""The model room (`animgan.model`): STC-GAN and the C-GAN baseline trained on built shards,
generation from a run, and evaluation.

* `config`: `TrainConfig` and the per-model defaults; `checkpoint`: the run folder and its
  checkpoint format (read by generation and evaluation).
* `fk`: differentiable forward kinematics of the canonical skeleton (torch).
* `networks`: LSTM generator, ST-GCN discriminator, label conditioning for the C-GAN.
* `data`: a torch Dataset straight over the Arrow shards, pose codes precomputed once.
* `losses`: L_ST and the discriminator's targets; `steps`: networks, optimisers, one training
  step, the val metrics and the metrics log; `distributed`: ranks (torchrun, DDP) and devices;
  `train`: the training loop and checkpoints (`train`); `curves`: the loss-curve figure;
  `sweep`: lambda selection.
* `generate`: generation to BVH with a stick-figure preview (`generate`).
* `evaluate`: candidates scored against references; `sampler`: a run sampled in memory;
  `metrics`: the metrics as pure functions; `recogniser`: the feature extractor; `report`:
  Markdown and figures.

The commands that run these (`animgan train`, `generate`, `evaluate`, `choose-lambdas`) are in
`animgan.commands`.

torch is only needed here (the data pipeline runs without it).
"""
