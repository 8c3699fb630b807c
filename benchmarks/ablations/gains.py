"""The gain study on a run's stored RMBIL fits (issue #15, target 4): every fit at every ``K_n`` with each outer loop.

Nothing is trained. Each ``rmbil`` fit of ``--run`` with ``--demos`` demonstrations (one per training seed) is loaded
and evaluated at every gain of ``--gains`` with every outer loop of ``--loops`` (:data:`sb3_rmbil.policies.OUTER_LOOPS`):

* on the flat env, on the cell's own evaluation stream of the demos sweep (``DEMOS_EVAL_SEED``), so that the
  ``"error"`` loop at the cell's evaluated gain repeats the cell's harness return (printed beside it, a check);
* with ``--terrains``, on every ``sb3_rmbil`` terrain built on the env, on the robustness experiment's stream
  (``ROBUST_EVAL_SEED``), as that experiment runs them: 1000 steps with falls ignored, normalized against the flat
  env's reference with termination ignored, plus the share of episodes without a fall (the env never
  signalled a termination) and the distance walked (``x_position``, m). Where the run's robustness experiment has
  measured the expert and the random policy on a terrain (episodes of the same length), each row also holds
  ``terrain_normalized``, against those two, the robustness table's ``norm. (terrain ref)``; the Markdown table
  then shows it.

Writes ``gains_<env>_n<demos>.json`` and ``.md`` into the run folder (``--out`` elsewhere) and refuses to overwrite.

    python -m benchmarks.ablations.gains --run benchmarks/results/hopper_cvae5 --env Hopper-v4 --demos 5
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.ablations import harness_returns, refuse_existing, stored_learners, write_result
from benchmarks.experiments.robustness import normalize, terrain_references, terrains_for
from benchmarks.harness.config import HarnessConfig
from benchmarks.harness.storage import env_tag
from benchmarks.seeds import DEMOS_EVAL_SEED, ROBUST_EVAL_SEED, eval_seed
from sb3_rmbil import demos
from sb3_rmbil.policies import OUTER_LOOPS

_DEFAULTS = HarnessConfig.__dataclass_fields__


def _rate(policy: Any, env_id: str, flat_env: str, episodes: int, seed: int, steps: int | None) -> dict[str, float]:
    """Normalized mean return and mean length; on a terrain (``steps`` given: falls ignored, ``steps`` long) also
    the share of episodes without a fall and the mean distance walked (m), as the robustness experiment records them
    (:func:`benchmarks.methods.evaluate_episodes`)."""
    kwargs = dict(ignore_termination=True, max_episode_steps=steps) if steps else {}
    out = M.evaluate_episodes(policy, env_id, episodes, seed, **kwargs)
    returns = np.asarray(out["returns"])
    termination = "ignored" if steps else "honoured"
    row = dict(mean_return=float(np.mean(returns)))
    row["normalized"] = float(np.mean(demos.normalize_return(flat_env, returns, termination)))
    row["mean_length"] = float(np.mean(out["lengths"]))
    if steps:
        row.update(no_fall=1.0 - float(np.mean(out["falls"])), distance=float(np.mean(out["distances"])))
    return row


def study(
    run: Path,
    env_id: str,
    n_demos: int,
    gains: list[float],
    loops: list[str],
    episodes: int,
    terrains: bool,
    steps: int,
) -> dict[str, Any]:
    """Every fit at every gain and loop, on the flat env (and the terrains): ``{"rows": [...]}``, one row per fit,
    gain, loop and env."""
    envs = terrains_for(env_id) if terrains else [env_id]
    rows = []
    for seed, learner in stored_learners(run, env_id, n_demos):
        policy = learner.model.policy
        try:
            harness = harness_returns(run, env_id, f"n{n_demos}_s{seed}")
        except FileNotFoundError:  # a fit whose cell was not evaluated
            harness = {}
        for env in envs:
            on_terrain = env != env_id
            refs = terrain_references(run, env, steps) if on_terrain else {}
            stream = eval_seed(ROBUST_EVAL_SEED if on_terrain else DEMOS_EVAL_SEED, seed)
            for loop in loops:
                for gain in gains:
                    policy.outer_loop, policy.gain = loop, gain
                    row = dict(seed=seed, env=env, loop=loop, gain=gain)
                    row.update(_rate(policy, env, env_id, episodes, stream, steps if on_terrain else None))
                    if refs:
                        row["terrain_normalized"] = normalize(row["mean_return"], refs)
                    rows.append(row)
                    print(json.dumps(row), flush=True)
        rows.append(dict(seed=seed, env=env_id, harness=harness))
    return dict(run=str(run), env=env_id, demos=n_demos, episodes=episodes, gains=gains, loops=loops, rows=rows)


def to_markdown(result: dict[str, Any]) -> str:
    """One table per env: rows are loops x gains, columns the seeds and their mean."""
    rated = [r for r in result["rows"] if "loop" in r]
    seeds = sorted({r["seed"] for r in rated})
    lines = [
        f"# Gain study, {result['env']}, {result['demos']} demonstrations ({result['episodes']} episodes per cell)",
        "",
        "Normalized return per training seed; `harness` is the cell's own evaluation, which the `error` loop at the",
        "evaluated gain repeats (same stream and fit).",
        "",
    ]
    harness = {r["seed"]: r["harness"] for r in result["rows"] if "harness" in r}
    for env in dict.fromkeys(r["env"] for r in rated):
        terrain = env != result["env"]
        lines += [f"## {env}", ""]
        key = "normalized"
        if terrain:
            if all("terrain_normalized" in r for r in rated if r["env"] == env):
                key = "terrain_normalized"
                ref = "the expert and random policy the run's robustness experiment measured on this terrain"
            else:
                ref = "the flat env's reference (the run has no robustness references for this terrain)"
            lines += [
                f"Per seed: normalized return against {ref} (share of episodes without a fall, mean distance walked).",
                "",
            ]
        lines += ["| loop | K_n | " + " | ".join(f"s{s}" for s in seeds) + " | mean |"]
        lines.append("|---|---|" + "---|" * (len(seeds) + 1))
        for loop in result["loops"]:
            for gain in result["gains"]:
                cells = {r["seed"]: r for r in rated if r["env"] == env and r["loop"] == loop and r["gain"] == gain}
                values = [cells[s][key] for s in seeds]
                text = [
                    f"{cells[s][key]:.3f}"
                    + (f" ({cells[s]['no_fall']:.2f} no fall, {cells[s]['distance']:.1f} m)" if terrain else "")
                    for s in seeds
                ]
                lines.append(f"| {loop} | {gain:g} | " + " | ".join(text) + f" | **{np.mean(values):.3f}** |")
        if not terrain:
            cells = [", ".join(f"{k} {v:.3f}" for k, v in harness.get(s, {}).items()) or "-" for s in seeds]
            lines.append("| harness | | " + " | ".join(cells) + " | |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.ablations.gains", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", type=Path, required=True, help="a harness run folder with rmbil fits")
    p.add_argument("--env", default="Hopper-v4")
    p.add_argument("--demos", type=int, required=True)
    p.add_argument("--gains", default="0.1,1,10", help="comma-separated K_n values")
    p.add_argument("--loops", default="error,trajectory", help=f"comma-separated outer loops, of {sorted(OUTER_LOOPS)}")
    p.add_argument("--episodes", type=int, default=_DEFAULTS["eval_episodes"].default)
    p.add_argument("--terrains", action="store_true", help="also every sb3_rmbil terrain built on the env")
    p.add_argument("--steps", type=int, default=_DEFAULTS["robust_steps"].default, help="episode length on terrains")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: the run folder)")
    args = p.parse_args(argv)
    try:
        gains = [float(g) for g in args.gains.split(",")]
        loops = OUTER_LOOPS.check_all(args.loops.split(","))
    except ValueError as err:
        p.error(str(err))
    if any(not np.isfinite(g) or g <= 0 for g in gains):
        p.error(f"--gains must be positive numbers, got {args.gains}")
    torch.set_num_threads(1)
    out = args.out or args.run
    stem = out / f"gains_{env_tag(args.env)}_n{args.demos}{'_terrains' if args.terrains else ''}"
    refuse_existing(stem)
    result = study(args.run, args.env, args.demos, gains, loops, args.episodes, args.terrains, args.steps)
    table = to_markdown(result)
    write_result(stem, result, table)


if __name__ == "__main__":
    main()
