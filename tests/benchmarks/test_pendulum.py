"""The 2-state pendulum of the speed benchmark: its expert stabilizes it, and the normalization is anchored."""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy

from benchmarks import pendulum as P


class _Act(BasePolicy):
    def __init__(self, fn) -> None:  # noqa: ANN001
        env = P.TorquePendulumEnv()
        super().__init__(env.observation_space, env.action_space)
        self.fn = fn

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return th.as_tensor(self.fn(observation.numpy()), dtype=th.float32)


def test_expert_stabilizes_upright_and_scores_one() -> None:
    (traj,) = P.make_demos(1, seed=0)
    assert traj.obs.shape == (P.EPISODE_STEPS + 1, 2) and np.abs(traj.obs[-1]).max() < 1e-2
    assert P.normalized_return(_Act(P.expert_action), 20, seed=1) == 1.0
    assert P.normalized_return(_Act(lambda o: np.zeros((len(o), 1))), 20, seed=1) == 0.0  # the passive anchor
    assert P.normalized_return(_Act(lambda o: 0.5 * P.expert_action(o.astype(np.float64))), 20, seed=1) < 0.99


def test_env_matches_the_demonstration_dynamics() -> None:
    env = P.TorquePendulumEnv()
    obs, _ = env.reset(seed=3)
    nxt, reward, terminated, truncated, _ = env.step(P.expert_action(obs.astype(np.float64)))
    np.testing.assert_allclose(nxt, P.step(obs.astype(np.float64), P.expert_action(obs.astype(np.float64))), rtol=1e-5)
    assert reward < 0 and not terminated and not truncated
