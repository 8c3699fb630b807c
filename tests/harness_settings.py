"""Tiny RMBIL settings for harness tests: every phase runs one short epoch, so a cell fits in about a second."""

TINY_RMBIL = dict(
    dynamics_hidden=(16,),
    controller_hidden=(16,),
    generator_hidden=(16,),
    dynamics_epochs=1,
    controller_epochs=1,
    robust_epochs=1,
    generator_epochs=1,
    windows_per_epoch=64,
    batch_size=32,
)
