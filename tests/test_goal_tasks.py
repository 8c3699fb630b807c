"""Tests of the scripted goal-conditioned experts and their shipped demonstrations (:mod:`sb3_rmbil.goal_tasks`)."""

from __future__ import annotations

import gymnasium as gym
import pytest
from imitation.data import types

from sb3_rmbil import demos, experts, goal_tasks

pytest.importorskip("gymnasium_robotics")

from benchmarks.experts import make_demos

TASKS = sorted(goal_tasks.GOAL_TASKS)


def test_every_task_has_demonstrations_an_expert_and_success_rates() -> None:
    assert TASKS == ["FetchPush-v2", "FetchReach-v2", "PointMaze_Medium-v3", "PointMaze_UMaze-v3"]
    for env_id in TASKS:
        assert env_id in demos.shipped_envs() and isinstance(experts.load(env_id), goal_tasks.ScriptedGoalExpert)
        ref = demos.reference_returns(env_id)["returns"]
        assert ref["expert"]["terminate"]["success_rate"] >= 0.9 > 0.2 > ref["random"]["terminate"]["success_rate"]


@pytest.mark.parametrize("env_id", TASKS)
@pytest.mark.parametrize("kind", list(demos.KINDS))
def test_demonstrations_are_dict_observations_of_the_envs_shapes(env_id: str, kind: str) -> None:
    """(That they regenerate bit for bit is ``tests/test_demos.py``'s, for every shipped env.)"""
    env = gym.make(env_id)
    first = demos.load(env_id, 1, kind=kind)[0]
    assert isinstance(first.obs, types.DictObs) and set(first.obs.keys()) == {"observation", "achieved_goal", "desired_goal"}
    for key, space in env.observation_space.spaces.items():
        assert first.obs.get(key).shape == (env.spec.max_episode_steps + 1, space.shape[0])
    assert first.acts.shape == (env.spec.max_episode_steps, env.action_space.shape[0])


def test_rejected_push_episodes_are_failures() -> None:
    info = demos.reference_returns("FetchPush-v2")["demos"]["deterministic"]
    assert info["n_rejected"] > 0
    env, expert = gym.make("FetchPush-v2"), experts.load("FetchPush-v2")
    assert not make_demos.rollout_episode(env, expert, info["rejected_seeds"][0], "deterministic")[3]


def test_shortest_path_goes_around_the_wall() -> None:
    u_maze = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]
    assert goal_tasks.shortest_path(u_maze, (1, 1), (3, 1)) == [(1, 1), (1, 2), (1, 3), (2, 3), (3, 3), (3, 2), (3, 1)]
    with pytest.raises(ValueError, match="cannot be reached"):
        goal_tasks.shortest_path([[0, 1, 0]], (0, 0), (0, 2))


def test_unknown_task_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="goal-conditioned task.*FetchReach-v2"):
        goal_tasks.make_expert("FetchSlide-v2")
