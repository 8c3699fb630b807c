"""Tiny settings for tests: every phase runs one or two short epochs, so a fit takes about a second; and a harness
configuration of such fits."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from benchmarks.harness import config as hconfig

#: The trainer's tests (``RMBIL(demos, **FAST)``): the tiny preset on 4-step windows.
FAST = dict(preset="tiny", horizon=4, dynamics_epochs=2, controller_epochs=1, robust_epochs=1, generator_epochs=1)

#: The harness's tests (a method's settings).

TINY_RMBIL = dict(
    dynamics_hidden=(16,),
    controller_hidden=(16,),
    generator_hidden=(16,),
    dynamics_epochs=1,
    controller_epochs=1,
    robust_epochs=1,
    generator_epochs=1,
    generator_closed_loop_epochs=1,
    windows_per_epoch=64,
    batch_size=32,
)

#: A BC fit of a few batches on one truncated demonstration: seconds.
TINY_BC = {"bc": dict(n_batches=5, log_interval=1)}


def harness_config(run_dir: Path, **kwargs: Any) -> hconfig.HarnessConfig:
    """A harness run of tiny fits (``TINY_BC`` unless ``method_settings`` is given): one episode per cell, 50-step
    demonstrations, one env, no progress bars."""
    base = dict(method_settings=TINY_BC, eval_episodes=1, max_demo_steps=50, eval_envs=1, progress=False)
    return hconfig.HarnessConfig(run_dir=run_dir, **{**base, **kwargs})
