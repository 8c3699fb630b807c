"""A known input-affine system ``dx/dt = a(x) + G(x) u`` for testing Propositions 3.1 and 3.2.

The state is 2-D and fully actuated, so the NDI law ``u_ndi = G^-1(x) (x_dot_r - a(x))`` is unique. The expert
drives the state onto the unit circle (a stable limit cycle) by inverting the true dynamics, with Gaussian action noise
so that the effect of ``u`` is identifiable from its demonstrations.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from imitation.data import types

DT = 0.05
SUBSTEPS = 10
HORIZON = 200
OMEGA, PULL = 1.5, 1.0
ACTION_NOISE = 0.3
U_MAX = 8.0


def drift(x: np.ndarray) -> np.ndarray:
    """``a(x)``: a damped pendulum-like drift."""
    return np.stack([x[..., 1], -np.sin(x[..., 0]) - 0.2 * x[..., 1]], axis=-1)


def input_matrix(x: np.ndarray) -> np.ndarray:
    """``G(x)``, invertible everywhere (determinant >= 1)."""
    g = np.zeros((*x.shape[:-1], 2, 2))
    g[..., 0, 0] = 1.0
    g[..., 1, 0] = 0.3 * np.sin(x[..., 0])
    g[..., 1, 1] = 1.0 + 0.5 * np.cos(x[..., 0]) ** 2
    return g


def step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Integrates one ZOH interval with RK4 sub-steps."""
    h = DT / SUBSTEPS

    def f(y: np.ndarray) -> np.ndarray:
        return drift(y) + (input_matrix(y) @ u[..., None])[..., 0]

    for _ in range(SUBSTEPS):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def desired_velocity(x: np.ndarray) -> np.ndarray:
    """The expert's target field: rotation plus attraction to the unit circle."""
    r2 = np.sum(x**2, axis=-1, keepdims=True)
    rot = np.stack([-x[..., 1], x[..., 0]], axis=-1)
    return OMEGA * rot + PULL * (1.0 - r2) * x


def ndi_action(x: np.ndarray, x_dot_ref: np.ndarray) -> np.ndarray:
    """The true NDI law ``G^-1(x) (x_dot_ref - a(x))`` (Eq. (6))."""
    return np.linalg.solve(input_matrix(x), (x_dot_ref - drift(x))[..., None])[..., 0]


class InputAffineEnv(gym.Env):
    """Gymnasium env of the system; the reward is ``-(|x| - 1)^2``: stay on the unit circle."""

    observation_space = spaces.Box(-5.0, 5.0, (2,), np.float32)
    action_space = spaces.Box(-U_MAX, U_MAX, (2,), np.float32)

    def __init__(self, start_radius: tuple[float, float] = (0.9, 1.1)) -> None:
        self.start_radius = start_radius
        self._x = np.zeros(2)
        self._t = 0

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        radius = self.np_random.uniform(*self.start_radius)
        angle = self.np_random.uniform(-np.pi, np.pi)
        self._x, self._t = radius * np.array([np.cos(angle), np.sin(angle)]), 0
        return self._x.astype(np.float32), {}

    def step(self, action):
        u = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -U_MAX, U_MAX)
        self._x = np.clip(step(self._x, u), -5.0, 5.0)
        self._t += 1
        reward = -float((np.linalg.norm(self._x) - 1.0) ** 2)
        return self._x.astype(np.float32), reward, False, self._t >= HORIZON, {}


def expert_action(x: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """The expert: NDI onto the desired field, plus Gaussian exploration noise when ``rng`` is given."""
    u = ndi_action(x, desired_velocity(x))
    if rng is not None:
        u = u + ACTION_NOISE * rng.standard_normal(u.shape)
    return np.clip(u, -U_MAX, U_MAX)


def run_policy(policy, env: InputAffineEnv, seed: int) -> tuple[float, np.ndarray]:
    """Return and visited states of one episode of ``policy(obs) -> action``."""
    obs, _ = env.reset(seed=seed)
    total, states = 0.0, [obs]
    for _ in range(HORIZON):
        obs, reward, _, truncated, _ = env.step(policy(obs))
        total += reward
        states.append(obs)
        if truncated:
            break
    return total, np.array(states)


def demonstrations(n_episodes: int, seed: int) -> list[types.Trajectory]:
    """Stochastic expert demonstrations of ``HORIZON`` steps."""
    rng = np.random.default_rng(seed)
    env = InputAffineEnv()
    trajs = []
    for k in range(n_episodes):
        obs, _ = env.reset(seed=seed * 1000 + k)
        all_obs, acts = [obs], []
        for _ in range(HORIZON):
            a = expert_action(obs.astype(np.float64), rng).astype(np.float32)
            obs, _, _, _, _ = env.step(a)
            all_obs.append(obs)
            acts.append(a)
        trajs.append(types.Trajectory(obs=np.array(all_obs), acts=np.array(acts), infos=None, terminal=False))
    return trajs
