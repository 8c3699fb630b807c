"""sb3_rmbil: Robust Model-Based Imitation Learning using Neural ODE (Lin et al., ICRA 2021).

``from sb3_rmbil import RMBIL`` gives the trainer; ``RMBIL(demonstrations, sample_period=dt).learn().policy`` is an SB3
policy. Importing the package registers the ``sb3_rmbil/*`` terrain environments with Gymnasium.

Gymnasium imports this package through its ``gymnasium.envs`` entry point at every ``import gymnasium``, so the heavy
names (torch, SB3, imitation) are loaded lazily, on first access. It also installs the loader fix of
:mod:`sb3_rmbil._triton_guard`, so that training after ``MUJOCO_GL=egl`` rendering does not segfault.
"""

from __future__ import annotations

import importlib
from typing import Any

from sb3_rmbil import _triton_guard

_triton_guard.install()  # before anything can load triton: headless MuJoCo (EGL) + training in one process

from sb3_rmbil.envs import register_envs  # noqa: E402
from sb3_rmbil.version import __version__  # noqa: E402

register_envs()

#: Public names and the module that defines each.
_LAZY = {
    "RMBIL": "sb3_rmbil.rmbil",
    "PhaseResult": "sb3_rmbil.training",
    "RMBILPolicy": "sb3_rmbil.policies",
    "RMBILEnsemble": "sb3_rmbil.ensemble",
    "RMBILEnsemblePolicy": "sb3_rmbil.ensemble",
    "RMBILConfig": "sb3_rmbil.presets",
    "PRESETS": "sb3_rmbil.presets",
    "demos": "sb3_rmbil.demos",
    "experts": "sb3_rmbil.experts",
    "diagnostics": "sb3_rmbil.diagnostics",
    "zoo": "sb3_rmbil.zoo",
    "UnidentifiableActionWarning": "sb3_rmbil.dataset",
}

__all__ = ["__version__", "register_envs", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = importlib.import_module(_LAZY[name])
        return module if module.__name__.endswith("." + name) else getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
