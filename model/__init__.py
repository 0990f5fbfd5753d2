"""The model room (`animgan.model`): STC-GAN and the C-GAN baseline trained on built shards,
generation from a run, and evaluation.

* `config`: `TrainConfig` and the per-model defaults; `checkpoint`: the run folder and its
  checkpoint format (read by generation and evaluation).
* `fk`: differentiable forward kinematics of the canonical skeleton (torch).
* `networks`: LSTM generator, ST-GCN discriminator, label conditioning for the C-GAN.
* `data`: a torch Dataset straight over the Arrow shards, pose codes precomputed once.
* `losses`: L_ST and the discriminator's targets; `train`: the training loop (`train`,
  `train_main`; torchrun for DDP); `curves`: the loss-curve figure; `sweep`: lambda selection.
* `generate`: generation to BVH with a stick-figure preview (`generate`, `generate_main`).
* `evaluate`: candidates scored against references; `metrics`: the metrics as pure functions;
  `recogniser`: the feature extractor; `report`: Markdown and figures.

torch is only needed here (the data pipeline runs without it).
"""
