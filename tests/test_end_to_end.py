"""End to end: imitation close to the expert, on the known system (test (d)) and on InvertedPendulum-v4."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from imitation.data import rollout
from imitation.data.wrappers import RolloutInfoWrapper
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_rmbil import RMBIL
from sb3_rmbil.zoo import LQRExpert
from tests import input_affine


def test_imitated_return_is_close_to_the_experts(affine_mbil) -> None:
    """(d): normalized return (expert = 1, random = 0) on the known input-affine system."""
    env = input_affine.InputAffineEnv()
    seeds = range(500, 505)
    ours = np.mean(
        [input_affine.run_policy(lambda o: affine_mbil.policy.predict(o, deterministic=True)[0], env, s)[0] for s in seeds]
    )
    expert = np.mean(
        [input_affine.run_policy(lambda o: input_affine.expert_action(o.astype(np.float64)), env, s)[0] for s in seeds]
    )
    # The uncontrolled system is stable, so the baseline is doing nothing: zero actions score about -36, the expert -0.5.
    nothing = np.mean([input_affine.run_policy(lambda o: np.zeros(2, np.float32), env, s)[0] for s in seeds])
    assert (ours - nothing) / (expert - nothing) > 0.85  # measured: 0.93


def test_inverted_pendulum_from_lqr_demonstrations() -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    venv = DummyVecEnv([lambda: RolloutInfoWrapper(gym.make("InvertedPendulum-v4"))])
    venv.seed(0)
    torch.manual_seed(0)
    demos = rollout.rollout(LQRExpert(), venv, rollout.make_sample_until(min_episodes=5), rng=rng, deterministic_policy=False)
    model = RMBIL(
        demos,
        observation_space=venv.observation_space,
        action_space=venv.action_space,
        rng=rng,
        sample_period=0.04,
        preset="tiny",
        horizon=8,
        dynamics_epochs=10,
        controller_epochs=5,
        robust_epochs=3,
        generator_epochs=10,
        sigma_x=0.1,
        noise_mode="every_step",
        gain=1.0,
    ).learn(progress_bar=False)
    mean, _ = evaluate_policy(model.policy, venv, n_eval_episodes=3, warn=False)
    assert mean >= 950  # the expert's return is 1000 (measured: RMBIL 1000 too)
