"""The observed torso height on the terrains: a run's stored fits and the expert, with the env's observation and
with the height measured from the ground (issue #15, target 5).

Nothing is trained. ``obs[0]`` of Hopper-v4 and Walker2d-v4 is the torso's absolute height, and uphill it carries an
offset that grows with the distance walked. Each fit of ``--method`` (``rmbil`` unless given; an RMBIL fit at its own
gain and outer loop) in ``--run`` with ``--demos`` demonstrations (one per training seed) and the shipped expert are
rated on every ``sb3_rmbil`` terrain built on the env twice: with the env's observation, and with
``height_obs_relative_to_ground=True`` (the height above the ground under the torso). The protocol is the robustness
experiment's (episodes of ``--steps`` steps with falls ignored) on the first ``--episodes`` reset seeds of each
training seed's robustness stream (the expert takes seed 0's). Each row has the mean return, the share of episodes
without a fall and the mean distance walked (m).

Writes ``height_obs_<env>_n<demos>.json`` and ``.md`` into the run folder (``--out`` elsewhere;
``..._n<demos>_<method>`` for a method other than ``rmbil``) and refuses to overwrite.

    python -m benchmarks.ablations.height_obs --run benchmarks/results/hopper_gac_x3 --env Hopper-v4 --demos 50
    python -m benchmarks.ablations.height_obs --run benchmarks/results/hopper_bc_terrains --env Hopper-v4 --demos 50 \
        --method bc
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.ablations import refuse_existing, stored_learners, write_result
from benchmarks.experiments.robustness import terrains_for
from benchmarks.harness.config import HarnessConfig
from benchmarks.harness.storage import env_tag
from benchmarks.seeds import ROBUST_EVAL_SEED, eval_seed
from sb3_rmbil import experts

_DEFAULTS = HarnessConfig.__dataclass_fields__


def _rate(policy: Any, terrain: str, episodes: int, seed: int, steps: int, relative: bool) -> dict[str, float]:
    out = M.evaluate_episodes(
        policy,
        terrain,
        episodes,
        eval_seed(ROBUST_EVAL_SEED, seed),
        ignore_termination=True,
        max_episode_steps=steps,
        env_kwargs=dict(height_obs_relative_to_ground=relative),
    )
    return dict(
        mean_return=float(np.mean(out["returns"])),
        no_fall=1.0 - float(np.mean(out["falls"])),
        distance=float(np.mean(out["distances"])),
    )


def study(run: Path, env_id: str, n_demos: int, episodes: int, steps: int, method: str = "rmbil") -> dict[str, Any]:
    """Every ``method`` fit and the expert on every terrain of ``env_id``, with each observation: ``{"rows": [...]}``."""
    terrains = terrains_for(env_id)[1:]
    if not terrains:
        raise SystemExit(f"{env_id} has no sb3_rmbil terrains.")
    policies = {"expert": (experts.load(env_id), 0)}
    for seed, learner in stored_learners(run, env_id, n_demos, method):
        policies[f"{method} s{seed}"] = (learner.policy, seed)
    rows = []
    for terrain in terrains:
        for name, (policy, seed) in policies.items():
            for relative in (False, True):
                row = dict(terrain=terrain, policy=name, seed=seed, relative_height=relative)
                row.update(_rate(policy, terrain, episodes, seed, steps, relative))
                rows.append(row)
                print(json.dumps(row), flush=True)
    return dict(run=str(run), env=env_id, method=method, demos=n_demos, episodes=episodes, steps=steps, rows=rows)


def to_markdown(result: dict[str, Any]) -> str:
    """One row per terrain and policy: each observation's return, share without a fall and distance."""
    lines = [
        f"# The observed torso height, {result['env']}, {result['demos']} demonstrations "
        f"({result['episodes']} episodes of {result['steps']} steps, falls ignored)",
        "",
        "| terrain | policy | absolute height: return, no fall, distance | height above the ground: return, no fall, "
        "distance |",
        "|---|---|---|---|",
    ]
    cells = {(r["terrain"], r["policy"], r["relative_height"]): r for r in result["rows"]}
    for terrain, policy in dict.fromkeys((r["terrain"], r["policy"]) for r in result["rows"]):
        text = [
            f"{c['mean_return']:.0f}, {100 * c['no_fall']:.0f} %, {c['distance']:.1f} m"
            for c in (cells[terrain, policy, False], cells[terrain, policy, True])
        ]
        lines.append(f"| {terrain} | {policy} | {text[0]} | {text[1]} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", type=Path, required=True, help="a harness run folder with fits of --method")
    p.add_argument("--method", default="rmbil", choices=sorted(M.METHODS), help="whose fits to rate")
    p.add_argument("--env", default="Hopper-v4")
    p.add_argument("--demos", type=int, required=True)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--steps", type=int, default=_DEFAULTS["robust_steps"].default, help="episode length")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: the run folder)")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.steps < 1:
        p.error("--episodes and --steps must be at least 1")
    torch.set_num_threads(1)
    suffix = "" if args.method == "rmbil" else f"_{args.method}"
    stem = (args.out or args.run) / f"height_obs_{env_tag(args.env)}_n{args.demos}{suffix}"
    refuse_existing(stem)
    result = study(args.run, args.env, args.demos, args.episodes, args.steps, args.method)
    write_result(stem, result, to_markdown(result))


if __name__ == "__main__":
    main()
