"""A 2-state torque-limited pendulum about its unstable upright equilibrium, with an analytic expert.

The small control task of the speed issue (#14): a state ``(theta, theta_dot)`` with ``theta = 0`` upright,
``theta_ddot = (g / l) sin(theta) - b theta_dot + u / (m l^2)``, ``|u| <= 12``, a sample period of 0.05 s (RK4 with 4
substeps) and 200 steps an episode. The expert is feedback linearization with a PD law (input-affine, smooth); its
demonstrations are deterministic, or carry Gaussian torque noise (``noise_std``) so that the effect of the action is
identifiable from them. The reward is ``-(theta^2 + 0.1 theta_dot^2 + 0.001 u^2)``; returns are normalized between
the passive pendulum's (no torque: it falls, 0) and the expert's (1) over the same start states. A uniformly random
torque would be a far lower anchor (doing nothing scores 0.91 against it), so it is not used.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from imitation.data import types
from stable_baselines3.common.policies import BasePolicy

GRAVITY, LENGTH, MASS, DAMPING, MAX_TORQUE = 9.81, 1.0, 1.0, 0.1, 12.0
SAMPLE_PERIOD, SUBSTEPS, EPISODE_STEPS = 0.05, 4, 200
KP, KD = 6.0, 4.0


def derivative(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``(theta_dot, theta_ddot)`` for states ``x`` (``(..., 2)``) and torques ``u`` (``(..., 1)``)."""
    theta, omega = x[..., 0], x[..., 1]
    accel = GRAVITY / LENGTH * np.sin(theta) - DAMPING * omega + u[..., 0] / (MASS * LENGTH**2)
    return np.stack([omega, accel], axis=-1)


def step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The state one sample period later under the held torque ``u`` (clipped to the limit)."""
    u = np.clip(u, -MAX_TORQUE, MAX_TORQUE)
    h = SAMPLE_PERIOD / SUBSTEPS
    for _ in range(SUBSTEPS):
        k1 = derivative(x, u)
        k2 = derivative(x + h / 2 * k1, u)
        k3 = derivative(x + h / 2 * k2, u)
        k4 = derivative(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def expert_action(x: np.ndarray) -> np.ndarray:
    """Feedback linearization: cancels gravity and damping, then a PD law to upright (clipped to the limit)."""
    theta, omega = x[..., 0], x[..., 1]
    u = MASS * LENGTH**2 * (-GRAVITY / LENGTH * np.sin(theta) + DAMPING * omega - KP * theta - KD * omega)
    return np.clip(u, -MAX_TORQUE, MAX_TORQUE)[..., None]


def reward(x: np.ndarray, u: np.ndarray) -> float:
    """Quadratic cost of the state and torque, negated."""
    return -float(x[0] ** 2 + 0.1 * x[1] ** 2 + 0.001 * u[0] ** 2)


class TorquePendulumEnv(gym.Env):
    """The pendulum as a Gymnasium env: starts at ``theta ~ U(-1, 1)``, ``theta_dot ~ U(-1, 1)``; 200 steps."""

    metadata: dict[str, Any] = {"render_modes": []}
    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-MAX_TORQUE, MAX_TORQUE, (1,), np.float32)
    dt = SAMPLE_PERIOD

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._x = self.np_random.uniform(-1.0, 1.0, size=2)
        self._t = 0
        return self._x.astype(np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        u = np.clip(np.asarray(action, dtype=np.float64).reshape(1), -MAX_TORQUE, MAX_TORQUE)
        r = reward(self._x, u)
        self._x = step(self._x, u)
        self._t += 1
        return self._x.astype(np.float32), r, False, self._t >= EPISODE_STEPS, {}


def make_demos(n: int, seed: int, noise_std: float = 0.0) -> list[types.Trajectory]:
    """``n`` expert episodes of 200 steps; with ``noise_std > 0`` the recorded (and applied) torque carries noise."""
    rng = np.random.default_rng(seed)
    trajs = []
    for _ in range(n):
        x = rng.uniform(-1.0, 1.0, size=2)
        obs, acts, rews = [x], [], []
        for _ in range(EPISODE_STEPS):
            u = np.clip(expert_action(x) + noise_std * rng.normal(size=1), -MAX_TORQUE, MAX_TORQUE)
            rews.append(reward(x, u))
            x = step(x, u)
            obs.append(x)
            acts.append(u)
        trajs.append(
            types.TrajectoryWithRew(
                obs=np.array(obs, np.float32),
                acts=np.array(acts, np.float32),
                infos=None,
                terminal=False,
                rews=np.array(rews, np.float32),
            )
        )
    return trajs


def episode_returns(act: Any, episodes: int, seed: int) -> np.ndarray:
    """Returns of ``act(obs_batch) -> actions`` over ``episodes`` episodes whose start states come from ``seed``."""
    x = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(episodes, 2))
    total = np.zeros(episodes)
    for _ in range(EPISODE_STEPS):
        u = np.clip(np.asarray(act(x.astype(np.float32)), dtype=np.float64).reshape(episodes, 1), -MAX_TORQUE, MAX_TORQUE)
        total -= x[:, 0] ** 2 + 0.1 * x[:, 1] ** 2 + 0.001 * u[:, 0] ** 2
        x = step(x, u)
    return total


def normalized_return(policy: BasePolicy, episodes: int, seed: int) -> float:
    """Mean return of ``policy`` (deterministic) between the passive pendulum's (0) and the expert's (1)."""
    learner = episode_returns(lambda o: policy.predict(o, deterministic=True)[0], episodes, seed).mean()
    expert = episode_returns(expert_action, episodes, seed).mean()
    passive = episode_returns(lambda o: np.zeros((len(o), 1)), episodes, seed).mean()
    return float((learner - passive) / (expert - passive))
