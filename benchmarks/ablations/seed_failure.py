"""Why an RMBIL seed fails, and whether anything offline sees it (issue #15, reliability).

For the one-model RMBIL fits of one env and number of demonstrations in a harness run folder, it measures:

* **offline** (no environment): the policy's action error on held-out (deterministic-expert) demonstration states,
  the implied action error, the Neural ODE's open-loop error after 10 and 50 steps, and the policy rolled out inside
  its own Neural ODE from held-out starts (``sb3_rmbil.diagnostics.model_rollout``);
* **cross-model** (no environment): the policy rolled out inside the *other* fits' Neural ODEs (same demonstrations),
  as the share of steps before a state leaves the demonstrations (nearest demonstrated state more than 1 away in
  normalized units);
* **real** (uses the environment, to explain, not to select): the first step at which the real closed loop leaves the
  demonstrations, and the fit's own 10-step open-loop error along its real trajectory, early and late;
* **ensembles**: the mean clipped action of all fits and of every pair (``sb3_rmbil.RMBILEnsemble.from_members``).

With ``--members``, the run's ``rmbil`` fits are ensembles (``--set rmbil.n_members=N``): it rates each member alone
and the ensemble on the tuning stream (``ensemble_members_<env>_n<demos>.md``; with ``--method mbil`` the run's MBIL
ensembles, ``ensemble_members_mbil_<env>_n<demos>.md``). With ``--singles`` it only rates each
single fit on the tuning stream, beside its harness return (``single_fits_<env>_n<demos>.md``): the comparison with
ensemble members alone, which are single fits of the same seeds. With ``--generators``, the run's single fits carry
several CVAEs (``--set rmbil.generator_members=N``): it rates each CVAE alone with the fit's own Neural ODE and
controller, and the mean reference the fit deploys, on the tuning stream (``generator_members_<env>_n<demos>.md``).

Returns are on the tuning stream (:data:`benchmarks.seeds.TUNE_EVAL_SEED`), never the harness's evaluation stream;
the fits' harness returns are read from the run's cells. Run::

    python -m benchmarks.ablations.seed_failure --run benchmarks/results/hopper_fast --env Hopper-v4 --demos 50

It writes ``seed_failure_<env>_n<demos>.json`` and ``.md`` into ``--out`` (default: the run folder) and refuses to
overwrite them.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.policies import BasePolicy

from benchmarks.ablations import harness_returns, refuse_existing, stored_fits, write_result
from benchmarks.harness.cells import fits_root
from benchmarks.harness.storage import env_tag
from benchmarks.methods.evaluation import evaluate_returns
from benchmarks.methods.policies import flat_part
from benchmarks.seeds import TUNE_EVAL_SEED
from sb3_rmbil import RMBIL, RMBILEnsemble, demos
from sb3_rmbil.diagnostics import implied_action_error, model_rollout, open_loop_error
from sb3_rmbil.generator import CVAEEnsemble, CVAEGenerator

#: Distance (normalized state units) to the nearest demonstrated state beyond which a state is "off the data".
OFF_DATA = 1.0


def _normalized_mean(env_id: str, returns: list[float]) -> float:
    return float(np.mean(demos.normalize_return(env_id, np.asarray(returns))))


def _harness_return(run: Path, env_id: str, name: str, model: RMBIL) -> float:
    """The normalized mean return of the ``rmbil`` cell ``name`` of ``run`` at the fit's training gain."""
    returns = harness_returns(run, env_id, name)
    return next(v for k, v in returns.items() if k in ("rmbil", f"rmbil[K={model.config.gain:g}]"))


@torch.no_grad()
def _action_mse(model: RMBIL, trajs) -> float:
    obs = np.concatenate([t.obs[:-1] for t in trajs]).astype(np.float32)
    acts = np.concatenate([t.acts for t in trajs]).astype(np.float32)
    pred, _ = model.policy.predict(obs, deterministic=True)
    norm = model.act_normalizer
    return torch.mean((norm(torch.as_tensor(pred)) - norm(torch.as_tensor(acts))) ** 2).item()


@torch.no_grad()
def _on_data_share(policy_fit: RMBIL, model_fit: RMBIL, starts: np.ndarray, cloud: np.ndarray, steps: int) -> float:
    """Mean share of ``steps`` before ``policy_fit``'s policy, rolled out in ``model_fit``'s Neural ODE, is off the data."""
    x = torch.as_tensor(starts, dtype=torch.float32)
    cloud_n = policy_fit.obs_normalizer(torch.as_tensor(cloud, dtype=torch.float32))
    low, high = (torch.as_tensor(b, dtype=torch.float32) for b in (policy_fit.action_space.low, policy_fit.action_space.high))
    first_off = torch.full((len(x),), steps, dtype=torch.long)
    for t in range(steps):
        u = torch.maximum(torch.minimum(policy_fit.policy._predict(x, deterministic=True), high), low)
        xn = model_fit.dynamics.step(model_fit.obs_normalizer(x), model_fit.act_normalizer(u), model_fit.sample_period)
        x = model_fit.obs_normalizer.inverse(xn)
        dist = torch.cdist(policy_fit.obs_normalizer(x), cloud_n).min(dim=1).values
        off = ~torch.isfinite(dist) | (dist > OFF_DATA)
        first_off = torch.where(off & (first_off == steps), torch.full_like(first_off, t), first_off)
    return first_off.float().mean().item() / steps


@torch.no_grad()
def _real_divergence(model: RMBIL, env_id: str, cloud: np.ndarray, episodes: int, seed: int) -> dict[str, float]:
    """First step off the data of the real closed loop, and the model's 10-step error along it (early / late)."""
    cloud_n = model.obs_normalizer(torch.as_tensor(cloud, dtype=torch.float32))
    env = gym.make(env_id)
    first, early, late, lengths = [], [], [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        states, actions = [obs], []
        while True:
            action, _ = model.policy.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            states.append(obs)
            actions.append(action)
            if terminated or truncated:
                break
        x = model.obs_normalizer(torch.as_tensor(np.asarray(states), dtype=torch.float32))
        u = model.act_normalizer(torch.as_tensor(np.asarray(actions), dtype=torch.float32))
        dist = torch.cdist(x, cloud_n).min(dim=1).values
        off = torch.nonzero(dist > OFF_DATA)
        first.append(int(off[0]) if len(off) else len(actions))
        lengths.append(len(actions))
        k = 10
        n = len(actions) - k
        if n > 0:
            pred = model.dynamics.rollout(x[:n], torch.stack([u[i : i + k] for i in range(n)]), model.sample_period)
            err = torch.mean((pred[:, -1] - x[k : k + n]) ** 2, dim=1)
            early.append(err[: min(50, n)].mean().item())
            late.append(err[min(50, n) - 1 :][-50:].mean().item())
    env.close()
    return dict(
        episode_length=float(np.mean(lengths)),
        first_step_off_data=float(np.mean(first)),
        open_loop_10_first_50_steps=float(np.mean(early)),
        open_loop_10_last_50_steps=float(np.mean(late)),
    )


def _finished_fits(run: Path, env_id: str, n_demos: int, method: str = "rmbil") -> tuple[Path, list[str]]:
    """The ``method`` fit folder of ``run`` for ``env_id`` and the names of its finished fits ``n<n_demos>_s*``
    (:func:`~benchmarks.ablations.stored_fits`), by training seed."""
    fits = stored_fits(run, env_id, n_demos, method)
    return fits_root(run, env_id, method), [folder.name for folder in fits.values()]


def analyse(run: Path, env_id: str, n_demos: int, episodes: int = 20, real_episodes: int = 4, steps: int = 300) -> dict:
    """Every measurement of the module docstring for the ``rmbil`` fits ``n<n_demos>_s*`` of ``run``."""
    fit_root, names = _finished_fits(run, env_id, n_demos)
    fits = {n: RMBIL.load(fit_root / n / "rmbil.zip", device="cpu") for n in names}
    train_sets = {n: json.loads((fit_root / n / "fit.json").read_text())["demo_indices"] for n in names}
    held = demos.load(env_id, None, kind="deterministic")[:20]  # never trained on: the deterministic expert's episodes
    stochastic = demos.load(env_id, None, kind="stochastic")
    cloud = np.concatenate([t.obs for t in stochastic]).astype(np.float32)
    starts = np.stack([t.obs[0] for t in held]).astype(np.float32)
    rows = {}
    for name, model in fits.items():
        inside = model_rollout(model, held, steps=steps, support=[stochastic[i] for i in train_sets[name]] + list(held))
        rows[name] = dict(
            harness_normalized=_harness_return(run, env_id, name, model),
            offline=dict(
                heldout_action_mse=_action_mse(model, held[:10]),
                implied_action_mse=implied_action_error(model, held[:10]),
                **{f"open_loop_mse_{k}": v for k, v in open_loop_error(model, held[:10], (10, 50)).items()},
                own_model_steps_on_data=inside["steps_on_support"] / steps,
            ),
            other_models_steps_on_data={
                other: _on_data_share(model, fits[other], starts, cloud, steps) for other in names if other != name
            },
            real=_real_divergence(model, env_id, cloud, real_episodes, TUNE_EVAL_SEED + 900),
        )
    ensembles = {}
    for size in range(2, len(names) + 1):
        for group in itertools.combinations(names, size):
            policy = RMBILEnsemble.from_members([fits[n] for n in group]).policy
            returns, _ = evaluate_returns(policy, env_id, episodes, TUNE_EVAL_SEED)
            ensembles["+".join(group)] = _normalized_mean(env_id, returns)
    singles = {}
    for name in names:
        returns, _ = evaluate_returns(fits[name].policy, env_id, episodes, TUNE_EVAL_SEED)
        singles[name] = _normalized_mean(env_id, returns)
    return dict(env_id=env_id, n_demos=n_demos, run=str(run), fits=rows, tuning_stream_single=singles, ensembles=ensembles)


def ensemble_members(run: Path, env_id: str, n_demos: int, episodes: int = 20, method: str = "rmbil") -> dict:
    """Each member of the ``method`` (``rmbil`` or ``mbil``) ensemble fits ``n<n_demos>_s*`` of ``run``, and the
    ensemble, on the tuning stream."""
    fit_root, cells = _finished_fits(run, env_id, n_demos, method)
    out = {}
    for name in cells:
        ensemble = RMBILEnsemble.load(fit_root / name / "rmbil.zip", device="cpu")
        members = {}
        for seed, member in zip(ensemble.seeds, ensemble.members, strict=True):
            returns, _ = evaluate_returns(member.policy, env_id, episodes, TUNE_EVAL_SEED)
            members[str(seed)] = _normalized_mean(env_id, returns)
        returns, _ = evaluate_returns(ensemble.policy, env_id, episodes, TUNE_EVAL_SEED)
        out[name] = dict(members=members, ensemble=_normalized_mean(env_id, returns))
    return dict(env_id=env_id, n_demos=n_demos, run=str(run), method=method, cells=out)


def single_fits(run: Path, env_id: str, n_demos: int, episodes: int = 20) -> dict:
    """Each single ``rmbil`` fit ``n<n_demos>_s*`` of ``run`` on the tuning stream, beside its harness return."""
    fit_root, names = _finished_fits(run, env_id, n_demos)
    out = {}
    for name in names:
        model = RMBIL.load(fit_root / name / "rmbil.zip", device="cpu")
        returns, _ = evaluate_returns(model.policy, env_id, episodes, TUNE_EVAL_SEED)
        out[name] = dict(tuning=_normalized_mean(env_id, returns), harness=_harness_return(run, env_id, name, model))
    return dict(env_id=env_id, n_demos=n_demos, run=str(run), fits=out)


@contextlib.contextmanager
def _tracking(model: RMBIL, cvae: CVAEGenerator) -> Iterator[BasePolicy]:
    """``model``'s own inference policy with ``cvae`` proposing the references instead of the fit's generator."""
    flat = flat_part(model.policy)
    fitted, flat.generator = flat.generator, cvae
    try:
        yield model.policy
    finally:
        flat.generator = fitted


def generator_members(run: Path, env_id: str, n_demos: int, episodes: int = 20) -> dict:
    """Each CVAE of the single ``rmbil`` fits ``n<n_demos>_s*`` of ``run`` alone, and their mean reference (the fit's
    own policy), on the tuning stream, beside the fit's harness return."""
    fit_root, names = _finished_fits(run, env_id, n_demos)
    out = {}
    for name in names:
        model = RMBIL.load(fit_root / name / "rmbil.zip", device="cpu")
        if not isinstance(model.generator, CVAEEnsemble):
            raise SystemExit(f"{fit_root / name} has one CVAE; --generators needs fits with generator_members > 1.")
        members = []
        for cvae in model.generator.members:
            with _tracking(model, cvae) as policy:
                returns, _ = evaluate_returns(policy, env_id, episodes, TUNE_EVAL_SEED)
            members.append(_normalized_mean(env_id, returns))
        returns, _ = evaluate_returns(model.policy, env_id, episodes, TUNE_EVAL_SEED)
        out[name] = dict(
            members=members,
            mean_reference=_normalized_mean(env_id, returns),
            harness=_harness_return(run, env_id, name, model),
        )
    return dict(env_id=env_id, n_demos=n_demos, run=str(run), episodes=episodes, cells=out)


def generators_to_markdown(result: dict) -> str:
    """:func:`generator_members` as a Markdown table."""
    lines = [
        f"# The CVAEs of single RMBIL fits: {result['env_id']}, {result['n_demos']} demonstrations (`{result['run']}`)",
        "",
        f"Normalized return on the tuning stream ({result['episodes']} episodes): each CVAE alone with the fit's Neural ODE "
        "and controller, their mean, and the fit's policy (the mean reference); then that policy on the harness stream.",
        "",
        "| cell | each CVAE alone | mean of those | mean reference, tuning | mean reference, harness |",
        "|---|---|---|---|---|",
    ]
    for name, row in result["cells"].items():
        alone = " / ".join(f"{v:.3f}" for v in row["members"])
        lines.append(
            f"| {name} | {alone} | {np.mean(row['members']):.3f} | {row['mean_reference']:.3f} | {row['harness']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def singles_to_markdown(result: dict) -> str:
    """:func:`single_fits` as a Markdown table."""
    lines = [
        f"# Single RMBIL fits: {result['env_id']}, {result['n_demos']} demonstrations (`{result['run']}`)",
        "",
        "Normalized return: the tuning stream (20 episodes) and the harness's evaluation stream (its cells).",
        "",
        "| fit | tuning stream | harness |",
        "|---|---|---|",
    ]
    lines += [f"| {name} | {row['tuning']:.3f} | {row['harness']:.3f} |" for name, row in result["fits"].items()]
    return "\n".join(lines) + "\n"


def members_to_markdown(result: dict) -> str:
    """:func:`ensemble_members` as a Markdown table."""
    lines = [
        f"# Members of the {result['method'].upper()} ensembles: {result['env_id']}, {result['n_demos']} "
        f"demonstrations (`{result['run']}`)",
        "",
        "Normalized return on the tuning stream (20 episodes), each member alone and the ensemble.",
        "",
        "| cell | members (seed: return) | ensemble |",
        "|---|---|---|",
    ]
    for name, row in result["cells"].items():
        members = ", ".join(f"{seed}: {value:.3f}" for seed, value in row["members"].items())
        lines.append(f"| {name} | {members} | {row['ensemble']:.3f} |")
    return "\n".join(lines) + "\n"


def to_markdown(result: dict) -> str:
    """The result as two Markdown tables."""
    lines = [
        f"# Why a seed fails: {result['env_id']}, {result['n_demos']} demonstrations (`{result['run']}`)",
        "",
        "| fit | harness | tuning stream | held-out action MSE | implied | open-loop 10 / 50 | own model on data | "
        "other models on data | real: first step off data / length | real: model 10-step error early / late |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in result["fits"].items():
        off, real = row["offline"], row["real"]
        others = " / ".join(f"{v:.2f}" for v in row["other_models_steps_on_data"].values())
        lines.append(
            f"| {name} | {row['harness_normalized']:.3f} | {result['tuning_stream_single'][name]:.3f} | "
            f"{off['heldout_action_mse']:.4f} | {off['implied_action_mse']:.4f} | {off['open_loop_mse_10']:.4f} / "
            f"{off['open_loop_mse_50']:.3f} | {off['own_model_steps_on_data']:.2f} | {others} | "
            f"{real['first_step_off_data']:.0f} / {real['episode_length']:.0f} | "
            f"{real['open_loop_10_first_50_steps']:.3f} / {real['open_loop_10_last_50_steps']:.3f} |"
        )
    lines += ["", "| mean-action ensemble | tuning stream |", "|---|---|"]
    lines += [f"| {group} | {value:.3f} |" for group, value in result["ensembles"].items()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.ablations.seed_failure", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", type=Path, required=True, help="a harness run folder with rmbil fits")
    p.add_argument("--env", default="Hopper-v4")
    p.add_argument("--demos", type=int, default=50)
    p.add_argument("--episodes", type=int, default=20, help="tuning-stream episodes per policy")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: the run folder)")
    p.add_argument("--members", action="store_true", help="the run's rmbil fits are ensembles: rate each member")
    p.add_argument("--singles", action="store_true", help="only rate each single fit on the tuning stream")
    p.add_argument("--generators", action="store_true", help="the fits carry several CVAEs: rate each one alone")
    p.add_argument("--method", default="rmbil", choices=["rmbil", "mbil"], help="with --members: whose ensembles")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    out = args.out or args.run
    modes = {"ensemble_members": args.members, "single_fits": args.singles, "generator_members": args.generators}
    if sum(modes.values()) > 1:
        raise SystemExit("pass at most one of --members, --singles and --generators.")
    if args.method != "rmbil" and not args.members:
        raise SystemExit(f"--method {args.method} rates ensemble members: pass --members too.")
    kind = next((k for k, on in modes.items() if on), "seed_failure")
    kind += "" if args.method == "rmbil" else f"_{args.method}"
    stem = out / f"{kind}_{env_tag(args.env)}_n{args.demos}"
    refuse_existing(stem)
    if args.members:
        result = ensemble_members(args.run, args.env, args.demos, args.episodes, args.method)
        table = members_to_markdown(result)
    elif args.generators:
        result = generator_members(args.run, args.env, args.demos, args.episodes)
        table = generators_to_markdown(result)
    elif args.singles:
        result = single_fits(args.run, args.env, args.demos, args.episodes)
        table = singles_to_markdown(result)
    else:
        result = analyse(args.run, args.env, args.demos, args.episodes)
        table = to_markdown(result)
    write_result(stem, result, table)


if __name__ == "__main__":
    main()
