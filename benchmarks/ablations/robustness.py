"""Robustness of the Hopper ablation's 50-demonstration fits on the paper's terrains (Fig. 4 protocol).

Every saved model of :mod:`benchmarks.ablations.hopper` (``<run>/models/*.zip``, and BC's ``*.pt``) is evaluated on
flat ``Hopper-v4`` and the three ``sb3_rmbil/Hopper*`` terrains for 1000 steps with termination ignored
(``sb3_rmbil.envs.IgnoreTermination``: a fallen robot keeps the +1 healthy bonus, as in the paper's v2 envs). Returns
are normalized with the expert's and a uniform-random policy's returns measured here under the same protocol.

Every policy starts from the same initial states: the harness's robustness stream of training seed 0
(:mod:`benchmarks.seeds`). Result files written before that used reset seed ``20_000``, the reference returns' random
seed, and are kept as they were.

Run ``python -m benchmarks.ablations.robustness --runs RUN [RUN ...] --episodes 20 --out FILE.json``.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.policies import BasePolicy

from benchmarks.methods.evaluation import evaluate_returns, random_policy
from benchmarks.methods.policies import load_policy_state, make_policy
from benchmarks.seeds import ROBUST_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL, experts

ENVS = ("Hopper-v4", "sb3_rmbil/HopperUneven-v0", "sb3_rmbil/HopperSlope05-v0", "sb3_rmbil/HopperSlope10-v0")
_CELL = re.compile(r"(?P<variant>.+)_(?P<kind>stochastic|deterministic)_(?P<n>\d+)demos_seed(?P<seed>\d+)")


class FallRecorder:
    """``evaluate_policy`` callback: per episode, the step of the first fall and the distance walked.

    A fall is the first step whose termination :class:`~sb3_rmbil.envs.IgnoreTermination` suppressed (where the
    standard protocol would have ended the episode); ``None`` when the robot never fell. The distance is the torso's
    final ``x_position``, and ``distance_at_fall`` its ``x_position`` at the fall (the final one when it never fell).
    Episodes are appended in the order ``evaluate_policy`` appends its returns.
    """

    def __init__(self) -> None:
        self.first_fall: list[int | None] = []
        self.distance: list[float] = []
        self.distance_at_fall: list[float] = []
        self._fall: dict[int, tuple[int, float]] = {}

    def __call__(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        """Records sub-env ``locals_["i"]``'s step."""
        i, info = locals_["i"], locals_["info"]
        x = float(info.get("x_position", np.nan))
        if info.get("termination_ignored") and i not in self._fall:
            self._fall[i] = (int(locals_["current_lengths"][i]), x)
        if locals_["done"]:
            step, at_fall = self._fall.pop(i, (None, x))
            self.first_fall.append(step)
            self.distance.append(x)
            self.distance_at_fall.append(at_fall)


def _load(path: Path) -> BasePolicy:
    if path.name.endswith(".pt"):  # BC's state dict; anything else is an RMBIL archive
        env = gym.make("Hopper-v4")
        return load_policy_state(make_policy(env.observation_space, env.action_space, "demo"), path)
    return RMBIL.load(path, device="cpu").policy


def _cell_name(path: Path) -> str:
    """The cell name of a saved model (names such as ``ac+noise0.01_...`` contain dots, so no ``Path.stem``)."""
    for suffix in (".zip", ".pt"):
        if path.name.endswith(suffix):
            return path.name[: -len(suffix)]
    return path.name


def table(results: list[dict[str, Any]]) -> str:
    """Markdown table: per policy and env, normalized mean ± std over the loaded result files ``results``.

    Every file measures the expert and a random policy again; the first file's are the references.
    """
    rows: dict[str, dict[str, list[float]]] = {}
    seeds: dict[str, set[str]] = {}
    refs: dict[str, dict[str, float]] = {}
    for index, result in enumerate(results):
        data = result["returns"]
        for env_id in ENVS:
            refs.setdefault(
                env_id, {"expert": float(np.mean(data["expert"][env_id])), "random": float(np.mean(data["random"][env_id]))}
            )
        for name, per_env in data.items():
            if name in ("expert", "random"):
                continue
            variant = name.split("/")[0]
            seeds.setdefault(variant, set()).add(f"{index}/{name}")
            for env_id, returns in per_env.items():
                rows.setdefault(variant, {}).setdefault(env_id, []).extend(returns)
    short = [e.split("/")[-1] for e in ENVS]
    lines = ["| policy | seeds | " + " | ".join(short) + " |", "|---|---|" + "---|" * len(ENVS)]
    lines.append("| expert (raw return) | - | " + " | ".join(f"{refs[e]['expert']:.0f}" for e in ENVS) + " |")
    lines.append("| random (raw return) | - | " + " | ".join(f"{refs[e]['random']:.0f}" for e in ENVS) + " |")
    for variant, per_env in sorted(rows.items()):
        cells = []
        for env_id in ENVS:
            ref = refs[env_id]
            norm = (np.asarray(per_env[env_id]) - ref["random"]) / (ref["expert"] - ref["random"])
            cells.append(f"{np.mean(norm):.2f} ± {np.std(norm):.2f}")
        lines.append(f"| {variant} | {len(seeds[variant])} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def falls_table(results: list[dict[str, Any]]) -> str:
    """Markdown table: per policy and env, the share of episodes with a fall, the median step of the first fall
    (over the episodes that fell), the mean distance at the fall (or at the end, if none) and the mean distance after
    1000 steps. Files without fall records are skipped; ``""`` when none has them.
    """
    pooled: dict[str, dict[str, dict[str, list]]] = {}
    for data in results:
        for name, per_env in data.get("first_fall", {}).items():
            for env_id in per_env:
                cell = pooled.setdefault(name.split("/")[0], {}).setdefault(env_id, {})
                for field in ("first_fall", "distance", "distance_at_fall"):
                    cell.setdefault(field, []).extend(data.get(field, {}).get(name, {}).get(env_id, []))
    if not pooled:
        return ""
    lines = ["| policy | " + " | ".join(e.split("/")[-1] for e in ENVS) + " |", "|---|" + "---|" * len(ENVS)]
    for variant, per_env in sorted(pooled.items()):
        cells = []
        for env_id in ENVS:
            cell = per_env.get(env_id, {"first_fall": []})
            fell = [v for v in cell["first_fall"] if v is not None]
            at = f"step {np.median(fell):.0f}" if fell else "-"
            at_fall = f"{np.mean(cell['distance_at_fall']):.1f} m" if cell.get("distance_at_fall") else "-"
            cells.append(
                f"{len(fell) / max(len(cell['first_fall']), 1):.0%} fell, {at}; {at_fall} / {np.mean(cell['distance']):.1f} m"
            )
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", nargs="+")
    parser.add_argument("--table", nargs="+", metavar="FILE", help="only print the table of these result files")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--n-demos", type=int, default=50)
    parser.add_argument("--out")
    args = parser.parse_args()
    if args.table:
        results = [json.loads(Path(path).read_text()) for path in args.table]
        print(table(results), end="")
        falls = falls_table(results)
        if falls:
            print(
                "\nFalls (the first step where the standard protocol would have ended the episode), median step of the"
                " fall, and distance walked at the fall / after 1000 steps:\n"
            )
            print(falls, end="")
        return
    if not (args.runs and args.out):
        parser.error("--runs and --out are required (or --table)")
    torch.set_num_threads(1)
    policies: dict[str, BasePolicy] = {
        "expert": experts.load("Hopper-v4"),
        "random": random_policy("Hopper-v4", ROBUST_EVAL_SEED),
    }
    for run in args.runs:
        for path in sorted(Path(run, "models").glob("*")):
            match = _CELL.fullmatch(_cell_name(path))
            if match and int(match["n"]) == args.n_demos:
                policies[f"{match['variant']}/seed{match['seed']}"] = _load(path)
    results: dict[str, dict[str, list[float]]] = {}
    fields = ("first_fall", "distance", "distance_at_fall")
    recorded: dict[str, dict[str, dict[str, list]]] = {field: {} for field in fields}
    for name, policy in policies.items():
        results[name] = {}
        for env_id in ENVS:
            recorder = FallRecorder()
            returns, _ = evaluate_returns(
                policy, env_id, args.episodes, eval_seed(ROBUST_EVAL_SEED, 0), ignore_termination=True, callback=recorder
            )
            results[name][env_id] = returns
            for field in fields:
                recorded[field].setdefault(name, {})[env_id] = getattr(recorder, field)
        print(name, {e.split("/")[-1]: round(float(np.mean(r))) for e, r in results[name].items()}, flush=True)
    with open(args.out, "x") as f:
        json.dump({"episodes": args.episodes, "envs": ENVS, "returns": results, **recorded}, f, indent=1)


if __name__ == "__main__":
    main()
