"""Generate the shipped expert demonstrations and reference returns from the shipped and the zoo's experts.

Examples::

    python -m benchmarks.experts.make_demos --env Hopper-v4            # (re)write sb3_rmbil/data/demos/Hopper-v4_*
    python -m benchmarks.experts.make_demos --env Hopper-v4 --check    # regenerate in memory, compare with the shipped files
    python -m benchmarks.experts.make_demos --env Pendulum-v1 MountainCarContinuous-v0   # the zoo (sb3_rmbil.zoo)

Both demonstration kinds use the env's own random initial states from ``env.reset(seed=s)`` with ``s = 0, 1, ...``;
episodes that fail are rejected (their seeds are recorded): an episode fails when it terminates before the env's time
limit, except on a task whose termination is its goal (``ZooTask.success_on_termination``: MountainCarContinuous), where
it fails when it reaches the time limit instead. Episodes of different lengths are padded (observations with the last
one, actions and rewards with zeros) and their lengths stored as ``lengths``. Stochastic
demonstrations draw the Gaussian noise of episode ``s`` from ``np.random.default_rng(s)``; the recorded action is the
executed one (clipped to the action space, as SB3's ``predict`` does). Reference returns use SB3's
``evaluate_policy`` on a ``make_vec_env(..., seed=10_000)`` env, 50 episodes, termination honoured and ignored
(``terminate_when_unhealthy=False``; HalfCheetah never terminates).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from benchmarks.methods.evaluation import random_policy
from sb3_rmbil import demos, experts
from sb3_rmbil.experts import ExpertPolicy
from sb3_rmbil.goal_tasks import GOAL_TASKS, ScriptedGoalExpert, is_success
from sb3_rmbil.zoo import ZOO, AnalyticExpert

Expert = ExpertPolicy | AnalyticExpert  # a ScriptedGoalExpert is an AnalyticExpert

N_EPISODES = 50
EVAL_SEED = 10_000
RANDOM_SEED = 20_000
# Envs whose MuJoCo termination can be switched off through gym.make kwargs.
IGNORE_TERMINATION_KWARGS: dict[str, dict[str, Any]] = {
    "Hopper-v4": dict(terminate_when_unhealthy=False),
    "Walker2d-v4": dict(terminate_when_unhealthy=False),
    "Ant-v4": dict(terminate_when_unhealthy=False),
    "Humanoid-v4": dict(terminate_when_unhealthy=False),
}
NEVER_TERMINATES = {"HalfCheetah-v4", "Swimmer-v4", "Reacher-v4", "Pendulum-v1", *GOAL_TASKS}
# Envs whose termination cannot be switched off: only the "terminate" reference is measured.
TERMINATION_ONLY = {"InvertedPendulum-v4", "InvertedDoublePendulum-v4", "MountainCarContinuous-v0"}


def success_on_termination(env_id: str) -> bool:
    """Whether ``terminated`` means that an episode of ``env_id`` reached its goal (not that it failed)."""
    return env_id in ZOO and ZOO[env_id].success_on_termination


def expert_action(policy: Expert, obs: Any, rng: np.random.Generator, kind: str, space: gym.spaces.Box) -> np.ndarray:
    """The action a demonstration of ``kind`` records on ``obs``: a clipped sample of the expert's Gaussian (noise from
    ``rng``, one draw per step) for ``"stochastic"``, its clipped mean for ``"deterministic"``; float32."""
    if kind == "stochastic":
        action = policy.sample(obs, rng, clip=True)
    else:
        action = np.clip(policy.distribution_params(obs)[0], space.low, space.high)
    return action.astype(np.float32)


def rollout_episode(env: gym.Env, policy: Expert, seed: int, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Run one episode from ``env.reset(seed=seed)``.

    Args:
        env: The (time-limited) environment.
        policy: Expert taking raw observations.
        seed: Reset seed (also seeds the Gaussian noise of stochastic episodes).
        kind: ``"stochastic"`` or ``"deterministic"``.

    Returns:
        ``(obs, acts, rews, success)``: float32 arrays (``obs`` a dict of them for a ``Dict`` observation space);
        ``success`` is True iff the episode reached the time limit without terminating (or, for a task whose goal
        ends it, terminated before the limit; for a goal-conditioned task, its ``info`` says success at the end).
    """
    env_id = env.spec.id if env.spec is not None else ""
    goal_ends = success_on_termination(env_id)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    all_obs, all_acts, all_rews = [obs], [], []
    while True:
        action = expert_action(policy, obs, rng, kind, env.action_space)
        obs, rew, terminated, truncated, info = env.step(action)
        all_obs.append(obs)
        all_acts.append(action)
        all_rews.append(rew)
        if terminated or truncated:
            success = is_success(env_id, info) if env_id in GOAL_TASKS else bool(terminated) == goal_ends
            return _stack_obs(all_obs), np.asarray(all_acts), np.asarray(all_rews, np.float32), success


def _stack_obs(all_obs: list[Any]) -> np.ndarray | dict[str, np.ndarray]:
    if isinstance(all_obs[0], dict):
        return {k: np.asarray([o[k] for o in all_obs], np.float32) for k in all_obs[0]}
    return np.asarray(all_obs, np.float32)


def make_kind(env_id: str, policy: Expert, kind: str, n_episodes: int) -> tuple[dict[str, np.ndarray], list[int]]:
    """Collect ``n_episodes`` successful episodes of one kind.

    Args:
        env_id: Gymnasium id.
        policy: The expert.
        kind: ``"stochastic"`` or ``"deterministic"``.
        n_episodes: Number of accepted episodes to collect.

    Returns:
        ``(arrays, rejected_seeds)`` where ``arrays`` has ``obs`` (``obs__<key>`` per key of a ``Dict`` space),
        ``acts``, ``rews``, ``seeds`` (and ``lengths`` when the episodes differ in length).
    """
    env = gym.make(env_id)
    assert env.spec is not None and env.spec.max_episode_steps is not None
    kept: list[tuple[Any, np.ndarray, np.ndarray]] = []
    seeds: list[int] = []
    rejected: list[int] = []
    seed = 0
    while len(kept) < n_episodes:
        if seed >= 20 * n_episodes:
            raise RuntimeError(f"{env_id} {kind}: only {len(kept)} full episodes out of {seed} seeds")
        if env_id in GOAL_TASKS:  # a fresh simulator each episode: Fetch's reset keeps MuJoCo's warm start
            env.close()
            env = gym.make(env_id)
        obs, acts, rews, full = rollout_episode(env, policy, seed, kind)
        if full:
            kept.append((obs, acts, rews))
            seeds.append(seed)
        else:
            rejected.append(seed)
        seed += 1
    env.close()
    lengths = np.asarray([len(k[1]) for k in kept], dtype=np.int64)
    longest = int(lengths.max())

    def pad(x: np.ndarray, n: int, edge: bool) -> np.ndarray:
        widths = [(0, n - len(x))] + [(0, 0)] * (x.ndim - 1)
        return np.pad(x, widths, mode="edge") if edge else np.pad(x, widths)

    if isinstance(kept[0][0], dict):  # Dict observations: one array per key, obs__<key>
        obs_arrays = {f"obs__{key}": np.stack([pad(k[0][key], longest + 1, True) for k in kept]) for key in kept[0][0]}
    else:
        obs_arrays = dict(obs=np.stack([pad(k[0], longest + 1, True) for k in kept]))
    arrays = dict(
        **obs_arrays,
        acts=np.stack([pad(k[1], longest, False) for k in kept]),
        rews=np.stack([pad(k[2], longest, False) for k in kept]),
        seeds=np.asarray(seeds, dtype=np.int64),
    )
    if (lengths != longest).any():
        arrays["lengths"] = lengths
    return arrays, rejected


def _stats(
    returns: list[float] | np.ndarray, lengths: list[int] | np.ndarray | None = None, limit: int | None = None
) -> dict[str, Any]:
    r = np.asarray(returns, dtype=np.float64)
    out: dict[str, Any] = dict(mean=float(r.mean()), std=float(r.std()), min=float(r.min()), max=float(r.max()), n=len(r))
    if lengths is not None:
        lens = np.asarray(lengths)
        out.update(mean_length=float(lens.mean()), n_full_length=int((lens == limit).sum()))
    return out


def reference_stats(env_id: str, policy: Expert, n_episodes: int) -> dict[str, dict[str, dict[str, Any]]]:
    """Expert (deterministic) and uniform-random returns, termination honoured and ignored.

    Args:
        env_id: Gymnasium id.
        policy: The expert.
        n_episodes: Episodes per measurement.

    Returns:
        ``{policy: {termination: stats}}`` (no ``"ignore_termination"`` for the envs of :data:`TERMINATION_ONLY`).
    """
    limit = gym.spec(env_id).max_episode_steps
    out: dict[str, dict[str, dict[str, Any]]] = {"expert": {}, "random": {}}
    settings = {"terminate": {}}
    if env_id in IGNORE_TERMINATION_KWARGS:
        settings["ignore_termination"] = IGNORE_TERMINATION_KWARGS[env_id]
    elif env_id not in NEVER_TERMINATES | TERMINATION_ONLY:
        raise ValueError(f"Don't know how to ignore termination for {env_id}")
    for key, env_kwargs in settings.items():
        for name in ("expert", "random"):
            venv = make_vec_env(env_id, n_envs=1, seed=EVAL_SEED, env_kwargs=env_kwargs)
            model = policy if name == "expert" else random_policy(env_id, RANDOM_SEED)
            successes: list[bool] = []

            def record(local: dict[str, Any], _: dict[str, Any], successes: list[bool] = successes) -> None:
                if env_id in GOAL_TASKS and local["done"]:
                    successes.append(is_success(env_id, local["info"]))

            rets, lens = evaluate_policy(
                model,
                venv,
                n_eval_episodes=n_episodes,
                deterministic=True,
                return_episode_rewards=True,
                warn=False,
                callback=record,
            )
            venv.close()
            out[name][key] = _stats(rets, lens, limit)
            if env_id in GOAL_TASKS:
                out[name][key]["success_rate"] = float(np.mean(successes))
    for name in out:
        if env_id in NEVER_TERMINATES:  # never terminates: both settings are the same measurement
            out[name]["ignore_termination"] = dict(out[name]["terminate"])
    return out


def generate(env_id: str, n_episodes: int = N_EPISODES) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
    """Generate both demonstration kinds and the reference JSON for ``env_id`` from its expert.

    Args:
        env_id: Gymnasium id with a shipped expert or one of the zoo (:mod:`sb3_rmbil.zoo`).
        n_episodes: Accepted episodes per kind.

    Returns:
        ``(arrays_per_kind, reference)``.
    """
    th.set_num_threads(1)
    th.manual_seed(0)
    np.random.seed(0)
    policy = experts.load(env_id)
    start = time.time()
    arrays: dict[str, dict[str, np.ndarray]] = {}
    demo_info: dict[str, Any] = {}
    for kind in demos.KINDS:
        arrays[kind], rejected = make_kind(env_id, policy, kind, n_episodes)
        demo_info[kind] = dict(
            returns=_stats(arrays[kind]["rews"].astype(np.float64).sum(axis=1)),
            **({"lengths": _stats(arrays[kind]["lengths"])} if "lengths" in arrays[kind] else {}),
            seeds=arrays[kind]["seeds"].tolist(),
            rejected_seeds=rejected,
            n_rejected=len(rejected),
        )
    returns = reference_stats(env_id, policy, n_episodes)
    if isinstance(policy, AnalyticExpert):
        algo = "scripted" if isinstance(policy, ScriptedGoalExpert) else "analytic"
        expert_info = dict(algo=algo, controller=type(policy).__name__, noise_std=policy.noise_std)
    else:
        meta = experts.metadata(env_id)
        expert_info = {
            "exported_algo_class": meta.get("algo"),
            "checkpoint": meta.get("source_model"),
            **meta.get("training", {}),
        }
    reference = dict(
        env_id=env_id,
        episode_length=gym.spec(env_id).max_episode_steps,
        n_episodes=n_episodes,
        returns=returns,
        eval=dict(
            seed=EVAL_SEED,
            random_policy_seed=RANDOM_SEED,
            expert_actions="deterministic (mean), clipped to the action space",
            ignore_termination_kwargs=IGNORE_TERMINATION_KWARGS.get(env_id, {}),
        ),
        demos=demo_info,
        expert=expert_info,
        generation_wall_clock_s=time.time() - start,
    )
    return arrays, reference


def _compare(env_id: str, arrays: dict[str, dict[str, np.ndarray]], reference: dict[str, Any], out_dir: Path) -> bool:
    ok = True
    for kind, arrs in arrays.items():
        with np.load(out_dir / f"{env_id}_{kind}.npz", allow_pickle=False) as shipped:
            for key, value in arrs.items():
                same = key in shipped.files and shipped[key].dtype == value.dtype and np.array_equal(shipped[key], value)
                print(f"{env_id} {kind:13s} {key:5s}: {'identical' if same else 'DIFFERENT'}")
                ok &= same
    with open(out_dir / f"{env_id}_reference.json") as f:
        shipped_ref = json.load(f)
    for key in ("returns", "demos"):
        same = json.loads(json.dumps(reference[key])) == shipped_ref[key]
        print(f"{env_id} reference {key}: {'identical' if same else 'DIFFERENT'}")
        ok &= same
    return ok


def markdown_table(env_ids: list[str]) -> str:
    """Markdown table of the shipped reference returns (for ``docs/experts.md``).

    Args:
        env_ids: Envs with shipped reference JSONs.

    Returns:
        The table.
    """

    def fmt(s: dict[str, Any]) -> str:
        return f"{s['mean']:.0f} ± {s['std']:.0f} [{s['min']:.0f}, {s['max']:.0f}]"

    lines = [
        "| env | training | expert, termination honoured | expert, termination ignored | random, honoured | random, ignored "
        "| stochastic demos (rejected seeds) | deterministic demos (rejected seeds) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for env_id in env_ids:
        ref = demos.reference_returns(env_id)
        r, d, e = ref["returns"], ref["demos"], ref["expert"]
        if e.get("algo") in ("analytic", "scripted"):
            train = f"{e['algo']} ({e['controller']}, noise std {e['noise_std']:g})"
        else:
            step = e.get("exported_timestep", e.get("total_timesteps"))
            total, minutes = e["total_timesteps"] / 1e6, e["wall_clock_s"] / 60
            train = f"{e.get('algo', '?')}, {step / 1e6:.2f}M of {total:.2f}M steps, {minutes:.0f} min"
        cells = [fmt(r[p][t]) if t in r[p] else "-" for p in ("expert", "random") for t in ("terminate", "ignore_termination")]
        demo_cells = [f"{fmt(d[k]['returns'])} ({d[k]['n_rejected']})" for k in demos.KINDS]
        lines.append("| " + " | ".join([env_id, train, *cells, *demo_cells]) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True, nargs="+")
    parser.add_argument("--n-episodes", type=int, default=N_EPISODES)
    parser.add_argument("--out", type=Path, default=demos.DEMOS_DIR)
    parser.add_argument("--check", action="store_true", help="compare with the files in --out instead of writing")
    parser.add_argument("--table", action="store_true", help="print the markdown table of the shipped reference returns")
    args = parser.parse_args(argv)
    if args.table:
        print(markdown_table(args.env))
        return 0
    ok = True
    for env_id in args.env:
        arrays, reference = generate(env_id, args.n_episodes)
        if args.check:
            ok &= _compare(env_id, arrays, reference, args.out)
            continue
        args.out.mkdir(parents=True, exist_ok=True)
        for kind, arrs in arrays.items():
            np.savez_compressed(args.out / f"{env_id}_{kind}.npz", **arrs)
        with open(args.out / f"{env_id}_reference.json", "w") as f:
            json.dump(reference, f, indent=2)
        print(json.dumps({k: reference[k] for k in ("returns", "expert")}, indent=2))
        for kind, info in reference["demos"].items():
            print(f"{env_id} {kind}: {info['returns']}, rejected seeds {info['rejected_seeds']}")
    if args.check:
        print("CHECK", "PASSED" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
