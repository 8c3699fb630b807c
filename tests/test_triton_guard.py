"""Headless rendering (MUJOCO_GL=egl) and training in one process, whatever the import order (sb3_rmbil._triton_guard)."""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(
    ctypes.util.find_library("EGL") is None, reason="libEGL is not installed: MUJOCO_GL=egl cannot load"
)

#: A user's script: gymnasium and mujoco first (mujoco loads EGL and the system's LLVM), then an RMBIL
#: fit (the first optimizer step imports torch._dynamo and triton), then a rendered frame.
_TRAIN_THEN_RENDER = """
import gymnasium as gym
import mujoco  # what gymnasium-robotics' plugin does at `import gymnasium` (without it, rendering comes first here)
import numpy as np
from imitation.data import types
from sb3_rmbil import RMBIL
rng = np.random.default_rng(0)
demos = [types.Trajectory(obs=rng.normal(size=(21, 3)), acts=rng.normal(size=(20, 1)), infos=None, terminal=True)]
epochs = dict(dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1)
RMBIL(demos, preset="tiny", **epochs).learn(progress_bar=False)
import sys
print("triton loaded:", "triton._C.libtriton" in sys.modules)
env = gym.make("Hopper-v4", render_mode="rgb_array", width=32, height=32)
env.reset(seed=0)
print("frame", env.render().shape)
"""

#: The bare clash: mujoco first, then sb3_rmbil, then a plain torch optimizer step (no gymnasium, no RMBIL).
_MUJOCO_FIRST = """
import mujoco, torch
import sb3_rmbil
p = torch.nn.Parameter(torch.zeros(3))
opt = torch.optim.Adam([p])
p.sum().backward()
opt.step()
print("frame", (1, 1, 1))
"""


def _run(script: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300)


@pytest.mark.parametrize("script", [_TRAIN_THEN_RENDER, _MUJOCO_FIRST], ids=["gymnasium_train_render", "mujoco_first"])
def test_egl_then_training_does_not_crash(script: str) -> None:
    run = _run(script)
    assert run.returncode == 0, f"exit {run.returncode} (139 or -11 is the EGL/triton segfault)\n{run.stderr[-3000:]}"
    assert "frame" in run.stdout


def test_install_is_idempotent() -> None:
    from sb3_rmbil import _triton_guard

    before = sum(isinstance(f, _triton_guard._DeepBindFinder) for f in sys.meta_path)
    _triton_guard.install()
    _triton_guard.install()
    assert sum(isinstance(f, _triton_guard._DeepBindFinder) for f in sys.meta_path) == before
