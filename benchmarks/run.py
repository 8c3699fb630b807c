"""Benchmark harness: RMBIL against BC, DART, GAIL and MBIL on one interface (paper Sec. IV and appendix D).

Examples::

    python -m benchmarks.run --env Hopper-v4 --methods rmbil,mbil,bc,dart,gail --demos 1,5,10,25,50 --seeds 3 --name my_hopper
    python -m benchmarks.run --env Hopper-v4 --experiment robustness --seeds 3 --name my_hopper   # reuses the 50-demo fits
    python -m benchmarks.run --env Hopper-v4 --experiment dynamics --seeds 3 --name my_hopper
    python -m benchmarks.run --quick --out-root /tmp/bench        # every method and experiment, tiny budgets (CI)
    python -m benchmarks.run --env Hopper-v4 --seeds 3 --name my_hopper --executor ray --workers 8   # cells as Ray tasks
    python -m benchmarks.run --methods bc,rmbil --set bc.n_members=1 --set rmbil.preset=rk4 --name my_variant

Results go to ``<out-root>/<name>/`` (default ``benchmarks/results/``). Re-running with the same ``--name`` resumes:
finished cells are skipped and never rewritten, and a run refuses settings other than those it started with. The
settings come from a preset of :data:`benchmarks.harness.presets.HARNESS_PRESETS` (``--quick`` picks ``"quick"``),
with single fields overridden by the flags. See
``docs/benchmarks.md`` for what each output means, and :mod:`benchmarks.experiments` for the folder layout.
"""

from __future__ import annotations

import argparse
import time
import warnings
from datetime import datetime
from pathlib import Path

ALL_METHODS = "rmbil,mbil,bc,dart,gail"
DEFAULT_RESULTS = Path(__file__).resolve().parent / "results"


def _ints(text: str) -> list[int]:
    """``"1,5,10"`` as integers.

    Raises:
        ValueError: Naming the bad list.
    """
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"expected comma-separated integers, got {text!r}") from None


def apply_overrides(method_settings: dict[str, dict], items: list[str]) -> dict[str, dict]:
    """``method_settings`` with ``--set METHOD.KEY=VALUE`` items applied (``VALUE`` read as JSON, else a string).

    The key is a setting of the learner (``Learner.defaults``, e.g. ``bc.n_members`` or ``rmbil.n_members``); for
    ``rmbil`` and ``mbil`` it may also be a field of ``sb3_rmbil.presets.RMBILConfig`` (an override of the preset),
    and ``preset`` must name one of ``sb3_rmbil.presets.PRESETS``.

    Raises:
        ValueError: For an item that is not ``METHOD.KEY=VALUE``, an unknown method, or an unknown key.
    """
    import json

    from benchmarks import methods as M
    from sb3_rmbil.presets import PRESETS, check_fields

    for item in items:
        target, sep, text = item.partition("=")
        method, dot, key = target.partition(".")
        if not (sep and dot and key):
            raise ValueError(f"--set expects METHOD.KEY=VALUE (e.g. bc.n_members=5), got {item!r}")
        M.parse_methods(method)
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        settings = M.get_method(method).defaults
        if method in ("rmbil", "mbil") and key == "preset":
            PRESETS.check(value)
        if key in settings and key != "overrides":
            method_settings[method][key] = value
        elif method in ("rmbil", "mbil"):
            try:
                check_fields({key: value})
            except TypeError as err:
                raise ValueError(f"{err} (or a setting of the learner: {sorted(settings)})") from None
            method_settings[method].setdefault("overrides", {})[key] = value
        else:
            raise ValueError(f"--set {item}: {method} has no setting {key!r}; valid: {sorted(settings)}")
    return method_settings


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Hopper-v4", help="env id(s), comma-separated (default Hopper-v4)")
    p.add_argument("--methods", default=None, help=f"comma-separated subset of {ALL_METHODS} (default: all)")
    p.add_argument("--demos", default=None, help="numbers of demonstrations (default 1,5,10,25,50; quick: 1)")
    p.add_argument("--seeds", type=int, default=None, help="training seeds 0..N-1 (default 3; quick: 1)")
    p.add_argument(
        "--seed-list", default=None, help="training seeds, comma-separated (e.g. 2: one seed again), instead of --seeds"
    )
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
    p.add_argument("--threads", type=int, default=1, help="torch threads per cell (default 1: one core)")
    p.add_argument("--executor", default="serial", choices=["serial", "ray"], help="run the cells here or as Ray tasks")
    p.add_argument("--address", default=None, help="with --executor ray: an existing cluster (default: a local one)")
    p.add_argument("--workers", type=int, default=None, help="with --executor ray: CPUs of the local cluster (all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="METHOD.KEY=VALUE",
        help="override one setting of a method (RMBIL: a field of RMBILConfig); repeatable",
    )
    return p


def training_seeds(seeds: int | None, seed_list: str | None, default: int) -> list[int]:
    """The training seeds of ``--seeds N`` (0..N-1) or ``--seed-list`` (those), ``0..default-1`` without either.

    Raises:
        ValueError: For both flags, a negative seed, a repeated seed or no seed.
    """
    if seed_list is None:
        return list(range(seeds if seeds is not None else default))
    if seeds is not None:
        raise ValueError("pass --seeds N (seeds 0..N-1) or --seed-list (those seeds), not both")
    chosen = _ints(seed_list)
    if not chosen or min(chosen) < 0 or len(set(chosen)) != len(chosen):
        raise ValueError(f"--seed-list needs distinct seeds >= 0, got {seed_list!r}")
    return chosen


def main(argv: list[str] | None = None) -> dict[str, dict[str, Path]]:
    """Runs the harness; returns the summary paths by experiment."""
    parser = build_parser()
    args = parser.parse_args(argv)
    import torch

    from benchmarks import methods as M
    from benchmarks.experiments import EXPERIMENTS, run_experiments
    from benchmarks.harness.config import HarnessConfig, RunSettingsError, UsageError
    from benchmarks.harness.presets import HARNESS_PRESETS

    warnings.filterwarnings("ignore", message="Converting a tensor with requires_grad=True to a scalar")
    torch.set_num_threads(max(1, args.threads))
    preset = HARNESS_PRESETS.get("quick" if args.quick else "default")
    try:  # every usage error is one line and exit status 2 (argparse's convention), before any work starts
        methods = M.parse_methods(args.methods or ALL_METHODS)
        n_demos = _ints(args.demos) if args.demos else list(preset.demos)
        dyn_demos = _ints(args.dyn_demos) if args.dyn_demos else list(preset.dyn_demos)
        seeds = training_seeds(args.seeds, args.seed_list, preset.seeds)
        robust_budgets = _ints(args.gail_robust_budgets) if args.gail_robust_budgets else None
        method_settings = apply_overrides(
            preset.method_settings(args.gail_steps, args.gail_checkpoint_every, robust_budgets), args.set
        )
    except ValueError as err:
        parser.error(str(err))
    experiments = (args.experiment or preset.experiments).split(",")
    experiments = list(EXPERIMENTS) if experiments == ["all"] else [e.strip() for e in experiments]
    envs = [e.strip() for e in args.env.split(",") if e.strip()]
    name = args.name or f"{'quick' if args.quick else 'run'}-{datetime.now():%Y%m%d-%H%M%S}"
    harness = dict(preset.harness)
    for key in ("eval_episodes", "robust_episodes", "robust_demos", "dyn_heldout"):
        if getattr(args, key) is not None:
            harness[key] = getattr(args, key)
    config = HarnessConfig(
        run_dir=(args.out_root or DEFAULT_RESULTS) / name,
        method_settings=method_settings,
        demo_kind=args.demo_kind,
        progress=not args.no_progress,
        executor=args.executor,
        ray_address=args.address,
        workers=args.workers,
        threads=max(1, args.threads),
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
