"""An analytic expert for ``InvertedPendulum-v4``: LQR on the MuJoCo model linearised at the upright equilibrium.

It needs no training and no shipped weights (the gains come from ``mujoco.mjd_transitionFD`` at construction), so the
end-to-end example and tests can generate demonstrations on any machine in seconds. With ``deterministic=False`` it
adds Gaussian exploration noise to its actions, which keeps the effect of the action identifiable from the demos.
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import scipy.linalg
import torch
from stable_baselines3.common.policies import BasePolicy

#: Env IDs this expert supports.
LQR_ENVS = ("InvertedPendulum-v4",)


def lqr_gain(env_id: str = "InvertedPendulum-v4", q: tuple[float, ...] = (1.0, 10.0, 1.0, 1.0), r: float = 0.1) -> np.ndarray:
    """Discrete-time LQR gain ``K`` (``u = -K obs``) at the env's reset equilibrium, per env step (frame skip included).

    Raises:
        ValueError: For an env other than those in :data:`LQR_ENVS`.
    """
    if env_id not in LQR_ENVS:
        raise ValueError(f"No LQR expert for {env_id!r}; supported envs are {list(LQR_ENVS)}.")
    env = gym.make(env_id).unwrapped
    model, data = env.model, env.data
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    n = 2 * model.nv
    a, b = np.zeros((n, n)), np.zeros((n, model.nu))
    mujoco.mjd_transitionFD(model, data, 1e-6, True, a, b, None, None)
    ad = np.linalg.matrix_power(a, env.frame_skip)
    bd = sum(np.linalg.matrix_power(a, k) for k in range(env.frame_skip)) @ b
    qm, rm = np.diag(q), r * np.eye(model.nu)
    p = scipy.linalg.solve_discrete_are(ad, bd, qm, rm)
    env.close()
    return np.linalg.solve(rm + bd.T @ p @ bd, bd.T @ p @ ad)


class LQRExpert(BasePolicy):
    """SB3 policy ``u = clip(-K obs + noise_std * eps)`` for ``InvertedPendulum-v4``.

    Args:
        env_id: One of :data:`LQR_ENVS`.
        noise_std: Standard deviation of the exploration noise used when ``deterministic=False``.
    """

    def __init__(self, env_id: str = "InvertedPendulum-v4", noise_std: float = 0.5) -> None:
        env = gym.make(env_id)
        super().__init__(env.observation_space, env.action_space)
        env.close()
        self.register_buffer("gain", torch.as_tensor(lqr_gain(env_id), dtype=torch.float32))
        self.noise_std = float(noise_std)

    def _predict(self, observation: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        action = -observation.float() @ self.gain.T
        if not deterministic:
            action = action + self.noise_std * torch.randn_like(action)
        return action
