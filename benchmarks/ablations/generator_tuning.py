"""Tuning cells for the CVAE generator alone: one RMBIL fit per tuning seed, then a fresh CVAE per variant.

Example::

    python -m benchmarks.ablations.generator_tuning --env PointMaze_UMaze-v3 --demos 20 --seeds 101,102 \
        --set generator_weight_decay=3 --name wd3

The generator is RMBIL's last phase, and nothing before it depends on its settings, so a variant of the generator
needs no new Neural ODE or controller. The first variant run on a seed fits the harness's RMBIL learner (with the
settings of the goal runs, :data:`benchmarks.ablations.goal_tuning.GOAL_RUN_SETTINGS`) on the demonstrations the
harness would pick for that seed (``--base-set`` items change its settings) and keeps it
(``<out>/fits/<env>/n<N>_s<seed>/rmbil.zip``, not committed). Every variant then loads it and trains a fresh CVAE,
initialized with the seed, with the base's settings and its ``--set`` items (fields of
:class:`~sb3_rmbil.presets.RMBILConfig`); so all variants of a seed share initial weights and batch draws
(``--draw d`` takes another sample of both, to see the spread of the CVAE's training noise; ``generator_members=K``
trains ``K`` fresh CVAEs whose references the policy averages; ``generator_hidden`` and ``latent_dim`` give them
another shape; ``generator_closed_loop_epochs`` above 0 refines the fresh CVAE in closed loop afterwards, as
``train()`` does). It writes one cell
(``<out>/<env>/<name>/n<N>_s<seed>.json``, written once; a finished cell is skipped). A cell holds:

* the policy's returns (and successes on a goal task) on 50 episodes of the tuning stream
  (``TUNE_EVAL_SEED + 1000 * seed``), reset seeds the harness never evaluates on;
* two offline measures on shipped demonstrations the fit did not train on (at most :data:`HELDOUT_DEMOS`): the mean
  squared error of the deterministic reference against the demonstrated next state (normalized units), and the
  share of the demonstrated actions' variance that the policy's actions explain (``action_r2``).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from imitation.data import types

from benchmarks import methods as M
from benchmarks.ablations.goal_tuning import kind_suffix, learner_settings, rate, tuning_parser, write_cells
from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from benchmarks.methods.policies import flat_part
from sb3_rmbil import RMBIL, goals
from sb3_rmbil.generator import CVAEEnsemble, make_generator, set_statistics

#: Held-out demonstrations scored offline per cell (the first ones not trained on).
HELDOUT_DEMOS = 30


def base_model(
    out: Path,
    env_id: str,
    n_demos: int,
    seed: int,
    demos: list[types.Trajectory],
    settings: dict[str, Any],
    demo_kind: str = "stochastic",
) -> tuple[RMBIL, float]:
    """The seed's RMBIL fit with the learner ``settings`` (trained once, then loaded) and its fit seconds.

    Raises:
        ValueError: If the stored fit was made with other settings.
    """
    path = out / "fits" / env_id / f"n{n_demos}_s{seed}{kind_suffix(demo_kind)}" / "rmbil.zip"
    info = path.with_name("fit.json")
    if path.exists():
        stored = json.loads(info.read_text())
        if stored["base_settings"] != settings:
            raise ValueError(
                f"{path} was fitted with {stored['base_settings']}, not {settings}: pass another --out for other "
                "--base-set items."
            )
        seconds = stored["fit_seconds"]
    else:
        learner = M.make_learner("rmbil", **settings)
        fit = learner.fit(demos, env_id, seed, progress_bar=False)
        path.parent.mkdir(parents=True, exist_ok=True)
        learner.model.save(path)
        info.write_text(json.dumps(dict(fit, base_settings=settings), indent=1, default=str))
        seconds = fit["fit_seconds"]
    # Always loaded with a seeded generator (a fresh fit too, not the model in memory): every variant draws the same
    # batches.
    return RMBIL.load(path, demonstrations=demos, rng=np.random.default_rng(seed)), seconds


def with_fresh_generator(base: RMBIL, overrides: dict[str, Any], seed: int, draw: int = 0) -> RMBIL:
    """A copy of ``base`` with ``overrides`` whose generator is re-initialized, ready to train.

    Draw 0 seeds the initial weights with ``seed`` and keeps ``base``'s batch draws; draw ``d > 0`` seeds both from
    ``(seed, d)``, another sample of the generator's training noise on the same Neural ODE and controller. An override
    of ``generator_members`` (which :meth:`~sb3_rmbil.RMBIL.with_settings` refuses, since it shapes a network) builds
    that many fresh generators, averaged as a :class:`~sb3_rmbil.generator.CVAEEnsemble`; ``generator_hidden``,
    ``latent_dim`` and ``generator_kind`` give them another shape or kind (``"reachable"``: the base's Neural ODE
    under a learned action).
    """
    overrides = dict(overrides)
    # the generator's own shape, which with_settings refuses because it shapes a trained network; the generator is new
    shape = dict(
        generator_members=overrides.pop("generator_members", base.config.generator_members),
        generator_hidden=tuple(overrides.pop("generator_hidden", base.config.generator_hidden)),
        latent_dim=overrides.pop("latent_dim", base.config.latent_dim),
        generator_kind=overrides.pop("generator_kind", base.config.generator_kind),
    )
    dataclasses.replace(base.config, **shape)  # validates the shape before any work
    if draw < 0:
        raise ValueError(f"draw must be >= 0, got {draw}.")
    rng = None if draw == 0 else np.random.default_rng([seed, draw])
    model = base.with_settings(rng=rng, **overrides)
    torch.manual_seed(seed if draw == 0 else int(np.random.SeedSequence([seed, draw]).generate_state(1)[0]))
    old = model.generator
    # the demonstrations' step spread, as set_demonstrations set it
    step_scale = (old.members[0] if isinstance(old, CVAEEnsemble) else old).step_scale.clone()
    fresh = make_generator(
        shape["generator_kind"],
        shape["generator_members"],
        old.state_dim,
        model.action_space.shape[0],
        model.dynamics,
        model.sample_period,
        shape["generator_hidden"],
        model.config.activation,
        shape["latent_dim"],
    ).to(model.device)
    set_statistics(fresh, step_scale, model.normalized_action_bounds())
    model.config = dataclasses.replace(model.config, **shape)
    # the model trains the generator it holds, and its policy tracks the references of the one it holds
    model.generator = flat_part(model.policy).generator = fresh
    return model


def state_pairs(model: RMBIL, trajs: Sequence[types.Trajectory]) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """The raw states ``x_t`` and ``x_{t+1}`` of ``trajs`` as ``model``'s flat state (a goal task's observation and
    goal), on its device, and the actions between them."""
    flat, _ = goals.flatten_demonstrations(trajs, None, flat_model=False)
    obs = torch.as_tensor(np.concatenate([t.obs[:-1] for t in flat]), dtype=torch.float32, device=model.device)
    nxt = torch.as_tensor(np.concatenate([t.obs[1:] for t in flat]), dtype=torch.float32, device=model.device)
    return obs, nxt, np.concatenate([t.acts for t in flat])


@torch.no_grad()
def offline_scores(model: RMBIL, held: Sequence[types.Trajectory]) -> dict[str, float]:
    """Reference error and action agreement of ``model`` on held-out demonstrations (see the module docstring)."""
    obs, nxt, acts = state_pairs(model, held)
    x, x_next = model.obs_normalizer(obs), model.obs_normalizer(nxt)
    ref = model.generator.reference(x, deterministic=True)
    pred = flat_part(model.policy)(obs, deterministic=True).cpu().numpy()  # the deployed policy, before SB3's clip
    pred = np.clip(pred, model.action_space.low, model.action_space.high)
    r2 = 1 - ((pred - acts) ** 2).sum() / ((acts - acts.mean(0)) ** 2).sum()
    return dict(reference_mse=float(torch.mean((ref - x_next) ** 2)), action_r2=float(r2))


def cell_demos(
    env_id: str, n_demos: int, seed: int, demo_kind: str = "stochastic"
) -> tuple[list[types.Trajectory], list[types.Trajectory]]:
    """The seed's training demonstrations (those the harness picks) and the held-out ones its cells are scored on
    offline (the first :data:`HELDOUT_DEMOS` others)."""
    pool = n_shipped(env_id, demo_kind)
    indices = demo_indices(n_demos, seed, pool)
    held = [i for i in range(pool) if i not in indices][:HELDOUT_DEMOS]
    return load_demos(env_id, indices, demo_kind), load_demos(env_id, held, demo_kind)


def run_cell(
    out: Path,
    env_id: str,
    overrides: dict[str, Any],
    n_demos: int,
    seed: int,
    episodes: int,
    base_settings: dict[str, Any],
    demo_kind: str = "stochastic",
    draw: int = 0,
) -> dict:
    """Trains and rates one variant's CVAE (its ``draw``, :func:`with_fresh_generator`) on the seed's base fit (on
    the shipped demonstrations of ``demo_kind``); returns the cell's record."""
    demos, held = cell_demos(env_id, n_demos, seed, demo_kind)
    base, base_seconds = base_model(out, env_id, n_demos, seed, demos, base_settings, demo_kind)
    model = with_fresh_generator(base, overrides, seed, draw)
    phase = model.train_generator(progress_bar=False)
    refined = {}
    if model.config.generator_closed_loop_epochs > 0:  # the variant's closed-loop refinement, as train() runs it
        r = model.train_generator_closed_loop(progress_bar=False)
        refined = dict(generator_closed_loop=dict(epochs=r.epochs, status=r.status, seconds=r.seconds, loss=r.loss))
    return dict(
        env_id=env_id,
        overrides=overrides,
        n_demos=n_demos,
        seed=seed,
        draw=draw,
        demo_kind=demo_kind,
        base_settings=base_settings,
        base_fit_seconds=base_seconds,
        generator=dict(epochs=phase.epochs, status=phase.status, seconds=phase.seconds, loss=phase.loss),
        **refined,
        **offline_scores(model, held),
        **rate(model.policy, env_id, episodes, seed),
    )


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    parser = tuning_parser(
        __doc__.split("\n\n")[0], Path(__file__).resolve().parents[1] / "results" / "generator_tuning", "101,102"
    )
    parser.add_argument("--base-set", action="append", default=[], metavar="KEY=VALUE", help="a setting of the base RMBIL fit")
    parser.add_argument(
        "--draw", type=int, default=0, help="which sample of the CVAE's initial weights and batches (0: the seed's own)"
    )
    args = parser.parse_args(argv)
    if args.draw < 0:
        parser.error(f"--draw must be >= 0, got {args.draw}")
    overrides = learner_settings("rmbil", args.set).get("overrides", {})  # each key checked as an RMBILConfig field
    if len(overrides) != len(args.set):
        parser.error("every --set item must be a field of RMBILConfig (the generator's settings)")
    base_settings = learner_settings("rmbil", args.base_set)
    write_cells(
        parser,
        args,
        lambda seed: run_cell(
            args.out, args.env, overrides, args.demos, seed, args.episodes, base_settings, args.demo_kind, args.draw
        ),
    )


if __name__ == "__main__":
    main()
