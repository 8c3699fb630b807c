"""Evaluation shared by every method and experiment: per-episode returns (and goal successes) with SB3's
``evaluate_policy``, the env's spaces, a uniform-random reference policy, and ``predict`` latency.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from imitation.data import types
from imitation.policies.base import RandomPolicy
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_rmbil import goal_tasks
from sb3_rmbil.envs import IgnoreTermination


def evaluate_episodes(
    policy: BasePolicy,
    env_id: str,
    n_episodes: int,
    seed: int,
    *,
    ignore_termination: bool = False,
    max_episode_steps: int | None = None,
    n_envs: int = 10,
    callback: Callable[[dict[str, Any], dict[str, Any]], None] | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, list]:
    """Per-episode returns, lengths and, on a goal-conditioned task, successes of ``policy`` (deterministic), with
    SB3's ``evaluate_policy``.

    Args:
        policy: Any SB3 policy.
        env_id: Gymnasium id.
        n_episodes: Episodes to run.
        seed: Seed of the first reset of sub-env 0 (sub-env ``i`` gets ``seed + i``); the same seed gives the same
            initial states.
        ignore_termination: Wrap in ``sb3_rmbil.envs.IgnoreTermination`` (episodes run to the time limit, falls keep
            the +1 healthy bonus).
        max_episode_steps: Time limit (None: the env's own).
        n_envs: Sub-envs stepped together (batched ``predict``); SB3 spreads the episodes over them without bias.
        callback: Passed to ``evaluate_policy``: called after every counted step of every sub-env with its locals.
        env_kwargs: Keyword arguments of ``gym.make`` (e.g. a terrain's ``height_obs_relative_to_ground``).

    Returns:
        ``returns`` and ``lengths``; for a task of :data:`sb3_rmbil.goal_tasks.GOAL_TASKS` ``successes``: whether
        the env's own success flag is set at the episode's last step; with ``ignore_termination`` ``falls``: whether
        the env would have ended the episode at some step (a fall, for the MuJoCo walkers) and ``distances``: how far
        ``info["x_position"]`` moved from the first step to the last (nan for an env without it). All in the order of
        ``returns``.
    """
    successes: list[bool] = []
    falls: list[bool] = []
    distances: list[float] = []
    goal_task = env_id in goal_tasks.GOAL_TASKS
    fallen: dict[int, bool] = {}  # per sub-env, over its current episode
    start_x: dict[int, float] = {}

    def on_step(local: dict[str, Any], globals_: dict[str, Any]) -> None:
        info, i = local["info"], local["i"]
        if ignore_termination:
            fallen[i] = fallen.get(i, False) or bool(info.get("termination_ignored", False))
            start_x.setdefault(i, float(info.get("x_position", np.nan)))
        # evaluate_policy counts the episode right after this call exactly when the step ends it and the Monitor
        # wrapper has put its "episode" summary in the info dict.
        if local["done"] and "episode" in info:
            if goal_task:
                successes.append(goal_tasks.is_success(env_id, info))
            if ignore_termination:
                falls.append(fallen.pop(i))
                distances.append(float(info.get("x_position", np.nan)) - start_x.pop(i))
        if callback is not None:
            callback(local, globals_)

    def make() -> gym.Env:
        env = gym.make(env_id, max_episode_steps=max_episode_steps, **(env_kwargs or {}))
        if ignore_termination:
            env = IgnoreTermination(env)
        return Monitor(env)  # outermost, so it sees the episode as the evaluation does

    venv = DummyVecEnv([make] * max(1, min(n_envs, n_episodes)))
    venv.seed(seed)
    try:
        returns, lengths = evaluate_policy(
            policy,
            venv,
            n_eval_episodes=n_episodes,
            deterministic=True,
            return_episode_rewards=True,
            warn=False,
            callback=on_step,
        )
    finally:
        venv.close()
    out: dict[str, list] = dict(returns=[float(r) for r in returns], lengths=[int(n) for n in lengths])
    if goal_task:
        if len(successes) != len(returns):
            raise RuntimeError(f"counted {len(successes)} successes for {len(returns)} episodes of {env_id}")
        out["successes"] = successes
    if ignore_termination:
        if len(falls) != len(returns):
            raise RuntimeError(f"counted {len(falls)} falls for {len(returns)} episodes of {env_id}")
        out.update(falls=falls, distances=distances)
    return out


def evaluate_returns(
    policy: BasePolicy, env_id: str, n_episodes: int, seed: int, **kwargs: Any
) -> tuple[list[float], list[int]]:
    """Per-episode returns and lengths of ``policy`` (deterministic): :func:`evaluate_episodes`, whose keyword
    arguments it takes, without the successes."""
    out = evaluate_episodes(policy, env_id, n_episodes, seed, **kwargs)
    return out["returns"], out["lengths"]


def env_spaces(env_id: str) -> tuple[spaces.Box, spaces.Box, float]:
    """Observation space, action space and sample period (``env.unwrapped.dt``; 1.0 for an env without one, such as
    ``MountainCarContinuous-v0``, whose time is counted in samples) of ``env_id``."""
    env = gym.make(env_id)
    try:
        return env.observation_space, env.action_space, float(getattr(env.unwrapped, "dt", 1.0))
    finally:
        env.close()


def random_policy(env_id: str, seed: int) -> RandomPolicy:
    """A uniform-random policy over ``env_id``'s action space (imitation's ``RandomPolicy``), its sampler seeded."""
    obs_space, act_space, _ = env_spaces(env_id)
    act_space.seed(seed)
    return RandomPolicy(obs_space, act_space)


def median_seconds(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> float:
    """Median wall-clock of ``fn()`` over ``repeats`` calls, after ``warmup`` calls, in seconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def alternating_seconds(fns: Mapping[str, Callable[[], Any]], repeats: int, warmup: int = 1) -> dict[str, np.ndarray]:
    """Wall-clock of each of ``fns`` over ``repeats`` rounds in which each is called once, in turn (the order reversed
    every other round), after ``warmup`` calls of each, in seconds. On a shared machine a slow spell slows every
    one of them alike, so the per-round ratios compare them."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    names = list(fns)
    times: dict[str, list[float]] = {name: [] for name in names}
    for i in range(repeats):
        for name in names if i % 2 else names[::-1]:
            start = time.perf_counter()
            fns[name]()
            times[name].append(time.perf_counter() - start)
    return {name: np.asarray(t) for name, t in times.items()}


def predict_latency_us(
    policy: BasePolicy, observation: np.ndarray | types.DictObs, repeats: int = 200, warmup: int = 20
) -> float:
    """Median wall-clock of ``policy.predict`` on one observation (an array, or a goal task's ``DictObs`` entry),
    deterministic, in microseconds."""
    if isinstance(observation, types.DictObs):
        obs: Any = {k: np.asarray(v, dtype=np.float32) for k, v in observation.items()}
    else:
        obs = np.asarray(observation, dtype=np.float32)
    return median_seconds(lambda: policy.predict(obs, deterministic=True), repeats, warmup) * 1e6


def n_transitions(demos: Sequence[types.Trajectory]) -> int:
    """Number of state-action pairs in ``demos``."""
    return int(sum(len(t.acts) for t in demos))
