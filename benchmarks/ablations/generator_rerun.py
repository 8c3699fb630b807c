"""The CVAE phase re-run on a harness run's stored RMBIL fits: a setting of the generator, paired, on evaluation seeds.

Each ``rmbil`` fit of ``--run`` with ``--demos`` demonstrations (one per training seed: a single fit, or an
ensemble of fits, :class:`~sb3_rmbil.RMBILEnsemble`) is loaded with the demonstrations its cell trained on
(``fit.json``'s ``demo_indices``). Its Neural ODE and controller are kept (every member's, in an ensemble), and the
CVAE phase is trained twice from the same fresh initial weights and batch draws (seeded by the training seed, or by
the member's seed, :func:`benchmarks.ablations.generator_tuning.with_fresh_generator`): once with the fit's own
settings (``control``) and once with the ``--set`` items (``variant``, fields of
:class:`~sb3_rmbil.presets.RMBILConfig`; ``generator_members``, ``generator_hidden`` and ``latent_dim`` too). Both
are rated as the demos sweep rates the cell: at the fit's training gain with the paper's outer loop, on the cell's
evaluation stream (``DEMOS_EVAL_SEED``).
The cell's own harness return is printed beside them.

The phases before the CVAE do not read its settings, so ``variant`` is what a fit with those settings would give on
that Neural ODE and controller, and the gap to ``control`` is the setting's effect with the CVAE's training noise
held fixed. Choose the setting on tuning seeds first (:mod:`benchmarks.ablations.generator_tuning`): this script
rates it on evaluation seeds. Nothing is written into the run's fits.

    python -m benchmarks.ablations.generator_rerun --run benchmarks/results/walker2d_seeds --env Walker2d-v4 \
        --demos 5 --set generator_action_consistency=1 --name gac1

Writes ``generator_rerun_<env>_n<demos>_<name>.json`` and ``.md`` into the run folder (``--out`` elsewhere) and
refuses to overwrite.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.ablations import harness_returns, refuse_existing, stored_fits, write_result
from benchmarks.ablations.generator_tuning import with_fresh_generator
from benchmarks.ablations.goal_tuning import learner_settings
from benchmarks.harness.cells import load_demos
from benchmarks.harness.storage import env_tag
from benchmarks.seeds import DEMOS_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL, RMBILEnsemble, demos


def fresh_cvae(base: RMBIL, overrides: dict[str, Any], seed: int) -> tuple[RMBIL, float]:
    """``base`` with a fresh CVAE trained with ``overrides`` (seeded by ``seed``), and the seconds it took."""
    model = with_fresh_generator(base, overrides, seed)
    start = time.perf_counter()
    model.train_generator(progress_bar=False)
    return model, time.perf_counter() - start


def rerun(
    folder: Path, fit: dict[str, Any], trajs: list, overrides: dict[str, Any], seed: int
) -> tuple[RMBIL | RMBILEnsemble, float]:
    """The fit in ``folder`` (``fit``: its ``fit.json``) with fresh CVAEs trained with ``overrides``, and their
    seconds: a single fit's seeded by the training ``seed``, an ensemble's member by member, each seeded by its own
    recorded seed."""
    if fit["settings"].get("n_members", 1) == 1:
        base = RMBIL.load(folder / "rmbil.zip", demonstrations=trajs, rng=np.random.default_rng(seed))
        return fresh_cvae(base, overrides, seed)
    ensemble = RMBILEnsemble.load(folder / "rmbil.zip", demonstrations=trajs)
    members, seconds = [], 0.0
    for member, member_seed in zip(ensemble.members, ensemble.seeds, strict=True):
        seeded = member.with_settings(rng=np.random.default_rng(member_seed))  # as RMBIL.load(..., rng=...) would
        model, spent = fresh_cvae(seeded, overrides, member_seed)
        members.append(model)
        seconds += spent
    return RMBILEnsemble.from_members(members, ensemble.seeds), seconds


def rate(model: RMBIL | RMBILEnsemble, env_id: str, episodes: int, seed: int) -> dict[str, Any]:
    """Normalized mean return (and success rate on a goal task) on the cell's demos-sweep evaluation stream."""
    out = M.evaluate_episodes(model.policy, env_id, episodes, eval_seed(DEMOS_EVAL_SEED, seed))
    row = dict(normalized=float(np.mean(demos.normalize_return(env_id, np.asarray(out["returns"])))))
    if out.get("successes") is not None:
        row["success_rate"] = float(np.mean(out["successes"]))
    return row


def study(run: Path, env_id: str, n_demos: int, overrides: dict[str, Any], seeds: list[int] | None) -> dict[str, Any]:
    """Every fit's control and variant CVAE, rated: ``{"rows": [...]}``, one row per training seed."""
    config = json.loads((run / "run.json").read_text())
    kind = config.get("demo_kind", "stochastic")
    rows = []
    for seed, folder in stored_fits(run, env_id, n_demos).items():
        if seeds is not None and seed not in seeds:
            continue
        fit = json.loads((folder / "fit.json").read_text())
        trajs = load_demos(env_id, fit["demo_indices"], fit["demo_kind"], fit["max_demo_steps"])
        row: dict[str, Any] = dict(seed=seed)
        try:
            row["harness"] = harness_returns(run, env_id, f"n{n_demos}_s{seed}")
        except FileNotFoundError:
            row["harness"] = {}
        for name, settings in (("control", {}), ("variant", overrides)):
            model, seconds = rerun(folder, fit, trajs, settings, seed)
            row[name] = dict(rate(model, env_id, config.get("eval_episodes", 50), seed), generator_seconds=seconds)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return dict(run=str(run), env=env_id, demos=n_demos, overrides=overrides, demo_kind=kind, rows=rows)


def to_markdown(result: dict[str, Any]) -> str:
    """One row per training seed and their mean: the harness cell, the control CVAE and the variant's."""
    rows = result["rows"]
    metric = "success_rate" if rows and "success_rate" in rows[0]["control"] else "normalized"
    lines = [
        f"# The CVAE phase re-run, {result['env']}, {result['demos']} demonstrations ({result['demo_kind']})",
        "",
        f"`variant`: {json.dumps(result['overrides'])}. `control`: a fresh CVAE with the fit's own settings, from the "
        f"same initial weights and batches. Metric: {metric.replace('_', ' ')} (the harness column: normalized return "
        "of the cell's own fit and CVAE at its training gain).",
        "",
        "| seed | harness | control | variant |",
        "|---|---|---|---|",
    ]
    for r in rows:
        harness = f"{next(iter(r['harness'].values())):.3f}" if r["harness"] else "-"  # the cell at its training gain
        lines.append(f"| {r['seed']} | {harness} | {r['control'][metric]:.3f} | {r['variant'][metric]:.3f} |")
    if rows:
        means = [np.mean([r[k][metric] for r in rows]) for k in ("control", "variant")]
        lines.append(f"| mean | | **{means[0]:.3f}** | **{means[1]:.3f}** |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.ablations.generator_rerun", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", type=Path, required=True, help="a harness run folder with rmbil fits (single fits or ensembles)")
    p.add_argument("--env", required=True)
    p.add_argument("--demos", type=int, required=True)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a setting of the CVAE phase")
    p.add_argument("--name", required=True, help="name of the variant (in the output file's name)")
    p.add_argument("--seeds", default=None, help="comma-separated training seeds (default: every fit)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: the run folder)")
    args = p.parse_args(argv)
    overrides = learner_settings("rmbil", args.set).get("overrides", {})
    if len(overrides) != len(args.set) or not overrides:
        p.error("give at least one --set item, each a field of RMBILConfig (the generator's settings)")
    torch.set_num_threads(1)
    stem = (args.out or args.run) / f"generator_rerun_{env_tag(args.env)}_n{args.demos}_{args.name}"
    refuse_existing(stem)
    seeds = None if args.seeds is None else [int(s) for s in args.seeds.split(",")]
    result = study(args.run, args.env, args.demos, overrides, seeds)
    write_result(stem, result, to_markdown(result))


if __name__ == "__main__":
    main()
