"""Benchmark harness: RMBIL against BC, DART, GAIL and MBIL on one interface (paper Sec. IV and appendix D).

Examples::

    python -m benchmarks.run --env Hopper-v4 --methods rmbil,mbil,bc,dart,gail --demos 1,5,10,25,50 --seeds 3 --name my_hopper
    python -m benchmarks.run --env Hopper-v4 --experiment robustness --seeds 3 --name my_hopper   # reuses the 50-demo fits
    python -m benchmarks.run --env Hopper-v4 --experiment dynamics --seeds 3 --name my_hopper
    python -m benchmarks.run --quick --out-root /tmp/bench        # every method and experiment, tiny budgets (CI)

Results go to ``<out-root>/<name>/`` (default ``benchmarks/results/``). Re-running with the same ``--name`` resumes:
finished cells are skipped and never rewritten, and a run refuses settings other than those it started with. See
``docs/benchmarks.md`` for what each output means, and :mod:`benchmarks.experiments` for the folder layout.
"""

from __future__ import annotations

import argparse
import copy
import time
import warnings
from datetime import datetime
from pathlib import Path
from typing import Any

#: The RMBIL configuration of the harness (``rmbil``, ``mbil`` and the dynamics experiment): a preset of
#: ``sb3_rmbil.presets.PRESETS`` plus overrides of any field of ``sb3_rmbil.presets.RMBILConfig``. The harness passes
#: ``sample_period=env.unwrapped.dt`` and the env's observation/action spaces itself. Changing it changes the
#: settings of the run: resume an existing run only with the settings it started with (else pass a new ``--name``).
RMBIL_CONFIG: dict[str, Any] = {
    "preset": "default",
    "overrides": {},
}

#: ``K_n`` values RMBIL is evaluated at (``model.policy.gain = k`` after one fit; paper Fig. 4: 0.1, 1 and 10).
RMBIL_EVAL_GAINS: list[float] = [0.1, 1.0, 10.0]

#: Overrides of the other learners' defaults (``benchmarks.methods``: ``BC_DEFAULTS``, ``DARTLearner.defaults``,
#: ``GAILLearner.defaults``; GAIL's PPO/discriminator settings start from ``GAIL_TUNED``).
METHOD_SETTINGS: dict[str, dict[str, Any]] = {"bc": {}, "dart": {}, "gail": {}, "mbil": {}}

#: The quick tier (CI): every method and experiment in a few minutes on 2 cores. Nothing here is meant to learn.
QUICK_RMBIL_OVERRIDES: dict[str, Any] = dict(dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1)
QUICK_METHOD_SETTINGS: dict[str, dict[str, Any]] = {
    "bc": dict(n_batches=20, log_interval=10),
    "dart": dict(n_batches=20, log_interval=10, rounds=1, max_episode_steps=100),
    "gail": dict(
        total_timesteps=128,
        checkpoint_every=64,
        checkpoint_eval_episodes=1,
        n_envs=1,
        ppo=dict(rollout_steps=64, batch_size=32, n_epochs=1),
        disc=dict(demo_batch_size=32, gen_replay_buffer_capacity=64, n_disc_updates_per_round=1),
    ),
}
QUICK_HARNESS: dict[str, Any] = dict(
    eval_episodes=2,
    robust_episodes=2,
    robust_steps=100,
    robust_demos=1,
    max_demo_steps=200,
    dyn_heldout=1,
    dyn_steps=20,
    eval_envs=2,
)

ALL_METHODS = "rmbil,mbil,bc,dart,gail"
DEFAULT_RESULTS = Path(__file__).resolve().parent / "results"


def method_settings(
    quick: bool = False,
    gail_steps: int | None = None,
    gail_every: int | None = None,
    gail_robust_budgets: list[int] | None = None,
) -> dict[str, dict]:
    """Per-method settings of the harness: :data:`RMBIL_CONFIG` for rmbil/mbil, :data:`METHOD_SETTINGS` for the rest.

    Args:
        quick: Apply the quick tier's tiny budgets.
        gail_steps: GAIL's training budget in env steps (overrides ``total_timesteps``).
        gail_every: Steps between GAIL checkpoints (overrides ``checkpoint_every``).
        gail_robust_budgets: GAIL checkpoints evaluated as ``gail[<budget>]`` in the robustness experiment (overrides
            ``robust_budgets``; None: every checkpoint).
    """
    rmbil = dict(preset=RMBIL_CONFIG["preset"], overrides=copy.deepcopy(RMBIL_CONFIG.get("overrides", {})))
    if quick:
        rmbil["overrides"].update(QUICK_RMBIL_OVERRIDES)
    out = {name: copy.deepcopy(s) for name, s in METHOD_SETTINGS.items()}
    out["rmbil"] = dict(rmbil, eval_gains=list(RMBIL_EVAL_GAINS))
    out["mbil"] = {**copy.deepcopy(rmbil), **out.get("mbil", {})}
    if quick:
        for name, s in QUICK_METHOD_SETTINGS.items():
            out[name] = {**out.get(name, {}), **copy.deepcopy(s)}
    if gail_steps is not None:
        out["gail"]["total_timesteps"] = int(gail_steps)
    if gail_every is not None:
        out["gail"]["checkpoint_every"] = int(gail_every)
    if gail_robust_budgets is not None:
        out["gail"]["robust_budgets"] = [int(b) for b in gail_robust_budgets]
    return out


def _ints(text: str) -> list[int]:
    """``"1,5,10"`` as integers.

    Raises:
        ValueError: Naming the bad list.
    """
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"expected comma-separated integers, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Hopper-v4", help="env id(s), comma-separated (default Hopper-v4)")
    p.add_argument("--methods", default=None, help=f"comma-separated subset of {ALL_METHODS} (default: all)")
    p.add_argument("--demos", default=None, help="numbers of demonstrations (default 1,5,10,25,50; quick: 1)")
    p.add_argument("--seeds", type=int, default=None, help="training seeds 0..N-1 (default 3; quick: 1)")
    p.add_argument(
        "--experiment", default=None, help="demos, robustness, dynamics, comma-separated, or all (default demos; quick: all)"
    )
    p.add_argument("--name", default=None, help="run name: a new folder, or an existing one to resume (default: the time)")
    p.add_argument("--out-root", type=Path, default=None, help=f"parent of the run folder (default {DEFAULT_RESULTS})")
    p.add_argument("--quick", action="store_true", help="tiny budgets: checks every method and output (CI)")
    p.add_argument("--eval-episodes", type=int, default=None, help="evaluation episodes per cell (default 50)")
    p.add_argument("--robust-episodes", type=int, default=None, help="episodes per terrain (default 50)")
    p.add_argument("--robust-demos", type=int, default=None, help="demonstrations of the robustness policies (default 50)")
    p.add_argument("--dyn-demos", default=None, help="training demonstrations of the dynamics experiment (default 40)")
    p.add_argument("--dyn-heldout", type=int, default=None, help="held-out demonstrations of the dynamics experiment (10)")
    p.add_argument("--gail-steps", type=int, default=None, help="GAIL training budget in env steps (default 1000000)")
    p.add_argument("--gail-checkpoint-every", type=int, default=None, help="steps between GAIL checkpoints (100000)")
    p.add_argument(
        "--gail-robust-budgets",
        default=None,
        help="GAIL checkpoints (steps, comma-separated) that the robustness experiment evaluates (default: all)",
    )
    p.add_argument("--demo-kind", default="stochastic", choices=["stochastic", "deterministic"])
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: one core)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def main(argv: list[str] | None = None) -> dict[str, dict[str, Path]]:
    """Runs the harness; returns the summary paths by experiment."""
    parser = build_parser()
    args = parser.parse_args(argv)
    import torch

    from benchmarks import methods as M
    from benchmarks.experiments import EXPERIMENTS, run_experiments
    from benchmarks.harness.config import HarnessConfig, RunSettingsError, UsageError

    warnings.filterwarnings("ignore", message="Converting a tensor with requires_grad=True to a scalar")
    torch.set_num_threads(max(1, args.threads))
    quick = args.quick
    try:  # every usage error is one line and exit status 2 (argparse's convention), before any work starts
        methods = M.parse_methods(args.methods or ALL_METHODS)
        n_demos = _ints(args.demos) if args.demos else ([1] if quick else [1, 5, 10, 25, 50])
        dyn_demos = _ints(args.dyn_demos) if args.dyn_demos else ([1] if quick else [40])
        robust_budgets = _ints(args.gail_robust_budgets) if args.gail_robust_budgets else None
    except ValueError as err:
        parser.error(str(err))
    experiments = (args.experiment or ("all" if quick else "demos")).split(",")
    experiments = list(EXPERIMENTS) if experiments == ["all"] else [e.strip() for e in experiments]
    envs = [e.strip() for e in args.env.split(",") if e.strip()]
    seeds = list(range(args.seeds if args.seeds is not None else (1 if quick else 3)))
    name = args.name or f"{'quick' if quick else 'run'}-{datetime.now():%Y%m%d-%H%M%S}"
    harness = dict(QUICK_HARNESS) if quick else {}
    for key in ("eval_episodes", "robust_episodes", "robust_demos", "dyn_heldout"):
        if getattr(args, key) is not None:
            harness[key] = getattr(args, key)
    config = HarnessConfig(
        run_dir=(args.out_root or DEFAULT_RESULTS) / name,
        method_settings=method_settings(quick, args.gail_steps, args.gail_checkpoint_every, robust_budgets),
        demo_kind=args.demo_kind,
        progress=not args.no_progress,
        **harness,
    )
    print(f"run folder: {config.run_dir}")
    start = time.perf_counter()
    try:
        out = run_experiments(config, experiments, envs, methods, n_demos, seeds, dyn_demos)
    except (UsageError, RunSettingsError) as err:
        parser.error(str(err))
    for experiment, paths in out.items():
        for kind, path in paths.items():
            print(f"{experiment:10} {kind:8} {path}")
    print(f"done in {time.perf_counter() - start:.0f} s")
    return out


if __name__ == "__main__":
    main()
