"""The smallest training settings the model tests use: seconds per run on one CPU thread."""

TINY = dict(
    batch_size=8,
    frames=8,
    g_hidden=16,
    d_channels=8,
    max_steps_per_epoch=2,
    neg_batch=2,
    progress=False,
    threads=1,
    tensorboard=False,
)
