"""Diagnostics of a fit: implied action error, open-loop error, input sensitivity."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from imitation.data import types

from sb3_rmbil import RMBIL, diagnostics
from tests import input_affine


def test_diagnose_on_the_input_affine_fit_is_small(affine_mbil) -> None:
    held_out = input_affine.demonstrations(n_episodes=3, seed=42)
    out = diagnostics.diagnose(affine_mbil, held_out)
    assert out["implied_action_mse"] < 0.05  # normalized; measured about 0.01
    assert out["open_loop_mse_1"] < out["open_loop_mse_50"] < 0.01


def _hopper_random_demos(n: int = 2, length: int = 60) -> list[types.Trajectory]:
    env = gym.make("Hopper-v4", terminate_when_unhealthy=False)
    env.action_space.seed(0)
    trajs = []
    for k in range(n):
        obs, _ = env.reset(seed=k)
        all_obs, acts = [obs], []
        for _ in range(length):
            a = env.action_space.sample()
            obs, *_ = env.step(a)
            all_obs.append(obs)
            acts.append(a)
        trajs.append(types.Trajectory(np.array(all_obs, np.float32), np.array(acts, np.float32), None, True))
    return trajs


def test_set_state_from_obs_reproduces_the_observation() -> None:
    env = gym.make("Hopper-v4")
    env.reset(seed=0)
    obs = _hopper_random_demos(1, 20)[0].obs[10].astype(np.float64)
    diagnostics._set_state_from_obs(env, obs)
    np.testing.assert_allclose(env.unwrapped._get_obs(), obs, atol=1e-6)
    with pytest.raises(ValueError, match="locomotion env"):
        diagnostics._set_state_from_obs(gym.make("InvertedPendulum-v4"), np.zeros(4))


def test_input_sensitivity_runs_and_rewards_a_learned_model() -> None:
    trajs = _hopper_random_demos()
    env = gym.make("Hopper-v4")
    model = RMBIL(
        trajs,
        observation_space=env.observation_space,
        action_space=env.action_space,
        preset="tiny",
        sample_period=env.unwrapped.dt,
        rng=np.random.default_rng(0),
    )
    untrained = diagnostics.input_sensitivity(model, env, trajs, n_states=50)
    model.train_dynamics(40, progress_bar=False)
    trained = diagnostics.input_sensitivity(model, env, trajs, n_states=50)
    assert set(trained) == {"r2", "cosine", "true_effect_rms", "one_step_rms"}
    assert trained["true_effect_rms"] > 0
    assert trained["r2"] > untrained["r2"] and trained["cosine"] > untrained["cosine"]


def test_model_rollout_separates_a_fitted_controller_from_a_random_one(affine_mbil) -> None:
    held_out = input_affine.demonstrations(n_episodes=4, seed=43)
    good = diagnostics.model_rollout(affine_mbil, held_out, steps=60, support=held_out)
    broken = affine_mbil.with_settings()
    for p in broken.controller.parameters():
        torch.nn.init.normal_(p, std=1.0)
    bad = diagnostics.model_rollout(broken, held_out, steps=60, support=held_out)
    assert good["support_distance_mean"] < 0.5 * bad["support_distance_mean"], (good, bad)
    assert good["steps_on_support"] > bad["steps_on_support"]
    assert good["time_indexed_mse_10"] < bad["time_indexed_mse_10"]
