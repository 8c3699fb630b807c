"""Tests of the zoo's analytic experts and their shipped demonstrations (:mod:`sb3_rmbil.zoo`)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from benchmarks.experts import make_demos
from sb3_rmbil import demos, experts, zoo

TASKS = sorted(zoo.ZOO)


def test_every_task_has_shipped_demonstrations_and_an_expert() -> None:
    assert TASKS == ["InvertedDoublePendulum-v4", "InvertedPendulum-v4", "MountainCarContinuous-v0", "Pendulum-v1"]
    for env_id in TASKS:
        assert env_id in demos.shipped_envs() and env_id in experts.shipped_envs()
        assert isinstance(experts.load(env_id), zoo.AnalyticExpert)


def test_unknown_envs_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="zoo task.*Pendulum-v1"):
        zoo.make_expert("Hopper-v4")
    with pytest.raises(ValueError, match="No LQR expert for 'Pendulum-v1'"):
        zoo.LQRExpert("Pendulum-v1")


@pytest.mark.parametrize("env_id", TASKS)
def test_expert_matches_its_reference_return(env_id: str) -> None:
    """The deterministic expert, from the reference's first evaluation start, scores within its measured range."""
    ref = demos.reference_returns(env_id)["returns"]["expert"]["terminate"]
    expert, env = zoo.make_expert(env_id), gym.make(env_id)
    obs, _ = env.reset(seed=123)
    total, done = 0.0, False
    while not done:
        action, _ = expert.predict(obs, deterministic=True)
        obs, rew, terminated, truncated, _ = env.step(action)
        total, done = total + float(rew), terminated or truncated
    assert ref["min"] - 0.05 * abs(ref["mean"]) <= total <= ref["max"] + 0.05 * abs(ref["mean"])


def test_episodes_of_different_lengths_lose_their_padding() -> None:
    """MountainCar's demonstrations end at the goal: ``load`` cuts each one to its own length."""
    arrays = demos.load_arrays("MountainCarContinuous-v0", "deterministic")
    trajs = demos.load("MountainCarContinuous-v0", None, kind="deterministic")
    lengths = [len(t.acts) for t in trajs]
    assert lengths == arrays["lengths"].tolist() and len(set(lengths)) > 1
    assert max(lengths) == arrays["acts"].shape[1] < gym.spec("MountainCarContinuous-v0").max_episode_steps
    for traj in trajs:
        assert len(traj.obs) == len(traj.acts) + 1 == len(traj.rews) + 1
        assert traj.obs[-1, 0] >= 0.45 and (traj.obs[:-1, 0] < 0.45).all()  # the goal, reached at the last step only
        assert traj.rews[-1] > 90
    assert "lengths" not in demos.load_arrays("InvertedDoublePendulum-v4", "stochastic")


def test_termination_that_cannot_be_switched_off_has_no_ignored_reference() -> None:
    with pytest.raises(ValueError, match="termination cannot be switched off.*honoured"):
        demos.normalize_return("InvertedDoublePendulum-v4", 100.0, "ignored")
    ref = demos.reference_returns("Pendulum-v1")["returns"]  # never terminates: both references are the same
    assert ref["expert"]["terminate"] == ref["expert"]["ignore_termination"]
    table = make_demos.markdown_table(["Pendulum-v1", "InvertedDoublePendulum-v4"])
    assert "analytic (PendulumSwingUp, noise std 0.4)" in table and "| - |" in table


def test_noise_is_gaussian_around_the_controller_and_reproducible() -> None:
    expert = zoo.make_expert("InvertedDoublePendulum-v4")
    obs = gym.make("InvertedDoublePendulum-v4").reset(seed=0)[0]
    mean, std = expert.distribution_params(obs)
    assert mean.shape == std.shape == (1,) and std[0] == pytest.approx(0.1)
    draws = np.stack([expert.sample(obs, np.random.default_rng(s), clip=False) for s in range(400)])
    assert abs(draws.mean() - mean[0]) < 0.03 and abs(draws.std() - 0.1) < 0.02
    np.testing.assert_array_equal(expert.sample(obs, np.random.default_rng(7)), expert.sample(obs, np.random.default_rng(7)))
    th.manual_seed(0)
    noisy = expert.predict(np.stack([obs] * 200), deterministic=False)[0]
    assert 0.07 < float(np.std(noisy - mean)) < 0.13


def test_pendulum_swing_up_pumps_then_catches() -> None:
    """Hanging at rest it pushes off; moving below upright it adds energy; near upright it is a PD law."""
    expert = zoo.PendulumSwingUp()
    hang = expert.distribution_params(np.array([-1.0, 0.0, 0.0], np.float32))[0]
    assert hang.tolist() == [1.0]
    below = expert.distribution_params(np.array([-1.0, 0.0, 2.0], np.float32))[0]  # energy below upright's: push along
    assert below[0] > 0
    near = expert.distribution_params(np.array([np.cos(0.1), np.sin(0.1), 0.0], np.float32))[0]
    assert near[0] == pytest.approx(-10.0 * 0.1, rel=1e-5)
