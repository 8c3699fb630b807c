"""The three experiments of the harness, one module each, and :func:`run_experiments`, which runs them in order.

* ``demos`` (paper Fig. 3, :mod:`benchmarks.experiments.demos`): normalized return against the number of
  demonstrations, per method and env.
* ``robustness`` (paper Fig. 4, :mod:`benchmarks.experiments.robustness`): the 50-demonstration policies on the flat
  env and the ``sb3_rmbil/*`` terrains, with termination ignored (``sb3_rmbil.envs.IgnoreTermination``: every episode
  runs 1000 steps and a fallen robot keeps the +1 healthy bonus, as the paper's v2 envs did).
* ``dynamics`` (appendix D, :mod:`benchmarks.experiments.dynamics`): RMBIL's Neural ODE against a one-step MLP, open
  loop on held-out demonstrations.

Layout of a run folder (``benchmarks/results/<run name>/``)::

    run.json                         global settings (write-once; a resume must match them)
    methods/<method>.json            each method's settings (write-once; a resume must match them)
    fits/<env>/<method>/n<N>_s<seed>/  one fit: fit.json (info, wall-clock, steps, queries, predict latency),
                                     the saved policy, log/ (imitation/SB3 CSV logs)
    demos/cells/<env>/<method>/n<N>_s<seed>.json           per-episode returns of every variant
    robustness/cells/<terrain>/<method>/s<seed>.json       same, on one terrain (plus _expert / _random references)
    dynamics/cells/<env>/n<N>_s<seed>.json (+ .npz)        open-loop errors (and predicted trajectories)
    <experiment>/returns.csv | errors.csv, table.md, plot.png   summaries of every cell present

A cell is finished when its file exists. Cell and fit files are written once (atomically, and never replaced): a
resumed run only adds missing cells (:mod:`benchmarks.harness`). The summaries are rebuilt from all cell files at the
end of every invocation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from benchmarks.experiments.demos import run_demos
from benchmarks.experiments.dynamics import run_dynamics
from benchmarks.experiments.robustness import run_robustness
from benchmarks.harness.cells import check_env, n_shipped
from benchmarks.harness.config import HarnessConfig, UsageError
from benchmarks.harness.storage import open_run
from sb3_rmbil import goal_tasks
from sb3_rmbil.registry import Registry

__all__ = ["EXPERIMENTS", "run_experiments"]

#: The experiments, by name, in the order :func:`run_experiments` runs them.
EXPERIMENTS: Registry[Callable[..., dict[str, Path]]] = Registry(
    "experiment", {"demos": run_demos, "robustness": run_robustness, "dynamics": run_dynamics}
)


def run_experiments(
    config: HarnessConfig,
    experiments: Sequence[str],
    envs: Sequence[str],
    methods: Sequence[str],
    n_demos_list: Sequence[int],
    seeds: Sequence[int],
    dyn_demos: Sequence[int],
) -> dict[str, dict[str, Path]]:
    """Runs the requested experiments in order (demos, robustness, dynamics) and returns their summary paths.

    Raises:
        UsageError: For an unknown experiment, an env without shipped demonstrations (or expert where needed), a
            number of demonstrations above what is shipped, or a goal-conditioned task with another experiment than
            demos or with GAIL.
        RunSettingsError: If a resumed run folder has other settings.
    """
    try:
        EXPERIMENTS.check_all(experiments)
    except ValueError as err:
        raise UsageError(str(err)) from None
    need_expert = "robustness" in experiments or "dart" in methods
    for env_id in envs:
        check_env(env_id, need_expert=need_expert)
        if env_id in goal_tasks.GOAL_TASKS:
            if set(experiments) != {"demos"}:
                raise UsageError(f"{env_id} is a goal-conditioned task: the harness runs only the demos experiment on it.")
            if "gail" in methods:
                raise UsageError(
                    f"{env_id} is a goal-conditioned task, which the harness's GAIL does not run (Dict observations); "
                    "leave gail out of --methods."
                )
        shipped = n_shipped(env_id, config.demo_kind)
        wanted = (list(n_demos_list) if "demos" in experiments else []) + (
            [config.robust_demos] if "robustness" in experiments else []
        )
        if any(not 1 <= n <= shipped for n in wanted):
            raise UsageError(f"{env_id}: numbers of demonstrations must be in [1, {shipped}], got {sorted(set(wanted))}")
        if "dynamics" in experiments and any(not 1 <= n <= shipped - config.dyn_heldout for n in dyn_demos):
            raise UsageError(
                f"{env_id}: the dynamics experiment trains on at most {shipped - config.dyn_heldout} demonstrations "
                f"({config.dyn_heldout} of {shipped} are held out), got {list(dyn_demos)}"
            )
    # Only the methods the requested experiments use: the dynamics experiment alone needs RMBIL's settings only.
    used = list(methods) if {"demos", "robustness"} & set(experiments) else []
    open_run(config, used + (["rmbil"] if "dynamics" in experiments and "rmbil" not in used else []))
    out: dict[str, dict[str, Path]] = {}
    if "demos" in experiments:
        out["demos"] = run_demos(config, envs, methods, n_demos_list, seeds)
    if "robustness" in experiments:
        out["robustness"] = run_robustness(config, envs, methods, seeds)
    if "dynamics" in experiments:
        out["dynamics"] = run_dynamics(config, envs, dyn_demos, seeds)
    return out
