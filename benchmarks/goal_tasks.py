"""One RMBIL fit on a goal-conditioned task, and its success rate on fresh episodes (issue #17, before the harness).

Example::

    python -m benchmarks.goal_tasks --env FetchReach-v2 --demos 20 --seed 0 \
        --json benchmarks/results/goal_tasks/FetchReach-v2_n20_s0.json

The fit uses the shipped stochastic demonstrations (the first ``--demos``), the default preset and
``sample_period=env.unwrapped.dt`` where the env has one; evaluation runs ``--episodes`` episodes from
``env.reset(seed=EVAL_SEED + i)``, seeds no demonstration uses, and counts the env's own success at the last step.
The harness (``benchmarks.run``) does not run these tasks yet.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from sb3_rmbil import RMBIL, demos
from sb3_rmbil.goal_tasks import is_success

#: First evaluation seed (the shipped demonstrations use reset seeds 0-99).
EVAL_SEED = 10_000


def success_rate(policy: Any, env_id: str, episodes: int, seed: int = EVAL_SEED) -> tuple[float, list[float]]:
    """Share of ``episodes`` fresh episodes that end in success, and their returns."""
    env = gym.make(env_id)
    successes, returns = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            action, _ = policy.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total, done = total + float(reward), terminated or truncated
        successes.append(is_success(env_id, info))
        returns.append(total)
    env.close()
    return float(np.mean(successes)), returns


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Command-line entry point; returns the result it prints."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--demos", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--preset", default="default")
    parser.add_argument("--json", type=Path, help="write the result here (never overwrites)")
    args = parser.parse_args(argv)
    if args.json is not None and args.json.exists():
        parser.error(f"--json {args.json} exists; choose another path.")
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    env = gym.make(args.env)
    dt = getattr(env.unwrapped, "dt", None)
    start = time.perf_counter()
    model = RMBIL(
        demos.load(args.env, args.demos),
        observation_space=env.observation_space,
        action_space=env.action_space,
        sample_period=dt,
        rng=np.random.default_rng(args.seed),
        preset=args.preset,
    ).learn(progress_bar=False)
    fit_seconds = time.perf_counter() - start
    rate, returns = success_rate(model.policy, args.env, args.episodes)
    expert = demos.reference_returns(args.env)["returns"]["expert"]["terminate"]
    result = dict(
        env_id=args.env,
        n_demos=args.demos,
        seed=args.seed,
        preset=args.preset,
        sample_period=dt,
        fit_seconds=fit_seconds,
        success_rate=rate,
        mean_return=float(np.mean(returns)),
        expert_success_rate=expert["success_rate"],
        expert_mean_return=expert["mean"],
        eval_seeds=[EVAL_SEED, EVAL_SEED + args.episodes - 1],
        action_excitation=model.action_excitation,
    )
    print(json.dumps(result, indent=1))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
