"""Tuning cells for the goal-conditioned tasks: one harness learner, fitted on tuning seeds, rated on the tuning stream.

Example::

    python -m benchmarks.ablations.goal_tuning --env PointMaze_UMaze-v3 --method rmbil --demos 20 --seeds 100,101 \
        --set generator_noise=0.3 --name gen0.3 --out benchmarks/results/goal_tuning

Each cell (``<out>/<env>/<name>/n<N>_s<seed>.json``, written once; a finished cell is skipped, so a stopped sweep
resumes) trains the harness's learner (``benchmarks.methods``, with the settings the goal runs use: RMBIL and MBIL as
one fit at ``K_n = 0.1``) on the demonstrations the harness would pick for that seed, and evaluates it on
``TUNE_EVAL_SEED + 1000 * seed``. Training seeds start at ``TUNING_SEEDS_FROM`` (100): no harness run trains with
them, and no harness evaluation starts where the tuning stream does (``benchmarks/seeds.py``).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from benchmarks.run import apply_overrides
from benchmarks.seeds import TUNE_EVAL_SEED, TUNING_SEEDS_FROM, eval_seed
from sb3_rmbil import demos

#: Settings of every learner as the goal runs of ``benchmarks/results/goal_harness`` use them.
GOAL_RUN_SETTINGS: dict[str, dict[str, Any]] = {"rmbil": dict(n_members=1, eval_gains=[0.1]), "mbil": dict(n_members=1)}


def learner_settings(method: str, items: list[str]) -> dict[str, Any]:
    """The learner's settings: :data:`GOAL_RUN_SETTINGS` with ``KEY=VALUE`` items, read as the harness reads
    ``--set METHOD.KEY=VALUE`` (:func:`benchmarks.run.apply_overrides`: a preset field of RMBIL goes to ``overrides``).

    Raises:
        ValueError: For an item that is not ``KEY=VALUE`` or names no setting of the method.
    """
    settings = {method: dict(GOAL_RUN_SETTINGS.get(method, {}))}
    return apply_overrides(settings, [f"{method}.{item}" for item in items])[method]


def rate(policy: Any, env_id: str, episodes: int, seed: int) -> dict[str, Any]:
    """``policy`` on ``episodes`` episodes of training seed ``seed``'s tuning stream: the stream's first seed, the
    seconds taken, the mean return, the per-episode outcomes of ``evaluate_episodes`` and, on a goal task, the
    success rate."""
    start = time.perf_counter()
    out = M.evaluate_episodes(policy, env_id, episodes, eval_seed(TUNE_EVAL_SEED, seed))
    rated = dict(
        eval_seed=eval_seed(TUNE_EVAL_SEED, seed),
        eval_seconds=time.perf_counter() - start,
        mean_return=float(np.mean(out["returns"])),
        **out,
    )
    if "successes" in out:
        rated["success_rate"] = float(np.mean(out["successes"]))
    return rated


def run_cell(
    env_id: str,
    method: str,
    settings: dict[str, Any],
    n_demos: int,
    seed: int,
    episodes: int,
    demo_kind: str = "stochastic",
) -> dict:
    """Fits and rates one cell on the shipped demonstrations of ``demo_kind``; returns its record, with the fit's
    phases (their epochs, final losses and stop reasons) where the learner reports them, as RMBIL and MBIL do."""
    indices = demo_indices(n_demos, seed, n_shipped(env_id, demo_kind))
    learner = M.make_learner(method, **settings)
    info = learner.fit(load_demos(env_id, indices, demo_kind), env_id, seed, progress_bar=False)
    return dict(
        env_id=env_id,
        method=method,
        settings=settings,
        n_demos=n_demos,
        seed=seed,
        demo_kind=demo_kind,
        fit_seconds=info["fit_seconds"],
        **({"phases": info["phases"]} if "phases" in info else {}),
        **rate(learner.policy, env_id, episodes, seed),
    )


def kind_suffix(demo_kind: str) -> str:
    """What a tuning cell's or base fit's name gets for ``demo_kind``: nothing for the stochastic default, else
    ``_<kind>`` (``n10_s100_deterministic``)."""
    return "" if demo_kind == "stochastic" else f"_{demo_kind}"


def tuning_parser(description: str, out: Path, seeds: str) -> argparse.ArgumentParser:
    """The options of every tuning-cell script: ``--env``, ``--demos``, ``--demo-kind``, ``--seeds``, ``--set``,
    ``--name``, ``--episodes`` and ``--out`` (default ``out``)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--env", required=True)
    parser.add_argument("--demos", type=int, default=20)
    parser.add_argument("--demo-kind", default="stochastic", choices=list(demos.KINDS), help="which shipped demonstrations")
    parser.add_argument("--seeds", default=seeds, help="comma-separated training seeds (>= 100)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--name", required=True, help="name of the variant (its folder)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--out", type=Path, default=out)
    return parser


def write_cells(parser: argparse.ArgumentParser, args: argparse.Namespace, make_record: Callable[[int], dict]) -> None:
    """Writes the cell ``<out>/<env>/<name>/n<N>_s<seed>.json`` (``n<N>_s<seed>_deterministic.json`` on
    deterministic demonstrations) of every tuning seed of ``args.seeds`` with ``make_record(seed)``, once: a
    finished cell is skipped. Exits through ``parser`` for a seed below 100."""
    seeds = [int(s) for s in args.seeds.split(",")]
    if min(seeds) < TUNING_SEEDS_FROM:
        parser.error(f"tuning seeds start at {TUNING_SEEDS_FROM}; harness runs train with 0, 1, 2, ...")
    torch.set_num_threads(1)
    for seed in seeds:
        path = args.out / args.env / args.name / f"n{args.demos}_s{seed}{kind_suffix(args.demo_kind)}.json"
        if path.exists():
            continue
        record = make_record(seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "x") as f:
            json.dump(record, f, indent=1)
        print(path, record.get("success_rate"), round(record["mean_return"], 2), flush=True)


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    parser = tuning_parser(
        __doc__.split("\n\n")[0], Path(__file__).resolve().parents[1] / "results" / "goal_tuning", "100,101"
    )
    parser.add_argument("--method", default="rmbil")
    args = parser.parse_args(argv)
    settings = learner_settings(args.method, args.set)
    write_cells(
        parser,
        args,
        lambda seed: run_cell(args.env, args.method, settings, args.demos, seed, args.episodes, args.demo_kind),
    )


if __name__ == "__main__":
    main()
