"""The envs' position dims (``sb3_rmbil.envs.position_dims``): the observation indices the ``"kinematic"`` loop carries."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from sb3_rmbil.envs import POSITION_DIMS, TERRAIN_ENV_IDS, position_dims

#: MuJoCo envs and the generalized positions their position dims must equal (after a reset and a few steps).
MUJOCO = {
    "Hopper-v4": lambda data: data.qpos[1:],
    "Walker2d-v4": lambda data: data.qpos[1:],
    "HalfCheetah-v4": lambda data: data.qpos[1:],
    "InvertedPendulum-v4": lambda data: data.qpos,
    "InvertedDoublePendulum-v4": lambda data: np.r_[data.qpos[:1], np.sin(data.qpos[1:]), np.cos(data.qpos[1:])],
}


@pytest.mark.parametrize("env_id", sorted(MUJOCO))
def test_mujoco_position_dims_are_the_generalized_positions(env_id: str) -> None:
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    dims = list(position_dims(env_id))
    np.testing.assert_allclose(obs[dims], MUJOCO[env_id](env.unwrapped.data), atol=1e-6)
    assert len(dims) < obs.shape[0]  # velocities follow


def test_classic_control_and_maze_layouts() -> None:
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    theta = env.unwrapped.state[0]
    np.testing.assert_allclose(obs[list(position_dims("Pendulum-v1"))], [np.cos(theta), np.sin(theta)], atol=1e-6)
    env = gym.make("MountainCarContinuous-v0")
    obs, _ = env.reset(seed=0)
    assert obs[list(position_dims("MountainCarContinuous-v0"))][0] == pytest.approx(env.unwrapped.state[0])
    assert position_dims("PointMaze_UMaze-v3") == (0, 1) == POSITION_DIMS["PointMaze_Medium-v3"]


def test_terrains_have_their_base_envs_dims_and_unknown_envs_are_refused() -> None:
    for env_id, kwargs in TERRAIN_ENV_IDS.items():
        assert position_dims(env_id) == position_dims(f"{kwargs['base_env']}-v4")
    with pytest.raises(ValueError, match="set policy.position_dims to the observation indices"):
        position_dims("FetchReach-v2")
