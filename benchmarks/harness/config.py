"""Everything an experiment of the harness needs besides its list of cells, and the harness's errors."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchmarks import methods as M

HARNESS_VERSION = 1


class RunSettingsError(RuntimeError):
    """A resumed run was asked to use settings other than those it was started with."""


class UsageError(ValueError):
    """An experiment, env or number of demonstrations the harness cannot run (raised before any work starts)."""


#: Fields of :class:`HarnessConfig` that do not shape results (left out of ``run.json``: a resume may change them).
_NOT_RESULTS = ("run_dir", "method_settings", "progress", "executor", "ray_address", "workers", "threads")


@dataclass
class HarnessConfig:
    """Everything an experiment needs besides the list of cells.

    Attributes:
        run_dir: The run folder.
        method_settings: Per method, the overrides of its learner's defaults.
        eval_episodes: Evaluation episodes per cell of the demos sweep (per training seed).
        robust_episodes: Evaluation episodes per terrain and policy.
        robust_steps: Episode length on the terrains (termination ignored).
        robust_demos: Demonstrations of the robustness policies.
        demo_kind: ``"stochastic"`` or ``"deterministic"`` shipped demonstrations.
        max_demo_steps: Truncate every demonstration to this many steps (quick tier); None keeps all 1000.
        dyn_heldout: Held-out demonstrations of the dynamics experiment (the last ones shipped).
        dyn_steps: Open-loop horizon override of the dynamics experiment (None: :data:`DYNAMICS_STEPS`).
        dyn_mlp_residual: The one-step MLP baseline predicts the increment (True) or the next state (False).
        eval_envs: Sub-envs stepped together in evaluation.
        progress: Show progress bars.
        executor: How the cells run: ``"serial"`` (this process) or ``"ray"`` (Ray tasks,
            :mod:`benchmarks.harness.executors`). The results do not depend on it.
        ray_address: Address of an existing Ray cluster (None: start a local one).
        workers: CPUs of the local Ray cluster (None: all of the machine's).
        threads: Torch threads per cell.
    """

    run_dir: Path
    method_settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    eval_episodes: int = 50
    robust_episodes: int = 50
    robust_steps: int = 1000
    robust_demos: int = 50
    demo_kind: str = "stochastic"
    max_demo_steps: int | None = None
    dyn_heldout: int = 10
    dyn_steps: int | None = None
    dyn_mlp_residual: bool = True
    eval_envs: int = 10
    progress: bool = True
    executor: str = "serial"
    ray_address: str | None = None
    workers: int | None = None
    threads: int = 1

    def fingerprint(self) -> dict[str, Any]:
        """The settings that shape cell results (stored in ``run.json``; a resume must match them)."""
        out = {k: v for k, v in dataclasses.asdict(self).items() if k not in _NOT_RESULTS}
        return dict(harness_version=HARNESS_VERSION, **out)

    def learner(self, method: str) -> M.Learner:
        """A fresh learner of ``method`` with this run's settings."""
        return M.make_learner(method, **self.method_settings.get(method, {}))
