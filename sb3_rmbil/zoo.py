"""The zoo: small control tasks with analytic experts, for the tests, the end-to-end example and the harness.

Every expert here is a closed-form controller: it needs no training and no shipped weights, so demonstrations can be
made on any machine in seconds. The tasks are gymnasium's own:

* ``InvertedPendulum-v4`` and ``InvertedDoublePendulum-v4``: discrete-time LQR on the MuJoCo model linearised at the
  upright equilibrium (``mujoco.mjd_transitionFD``, frame skip included);
* ``Pendulum-v1``: swing-up by energy pumping, then a PD law about upright;
* ``MountainCarContinuous-v0``: energy pumping, the force following the sign of the velocity (a smooth ``tanh``).

Each expert is an SB3 :class:`~stable_baselines3.common.policies.BasePolicy` taking raw observations, with the
interface of :class:`sb3_rmbil.experts.ExpertPolicy`: ``predict(obs, deterministic=True)`` gives the controller's
action; ``deterministic=False`` and :meth:`AnalyticExpert.sample` add Gaussian exploration noise of
``noise_std``, which keeps the effect of the action identifiable from the demonstrations. :func:`make_expert` builds
one by env id; :data:`ZOO` lists them.

Example::

    from sb3_rmbil import zoo

    expert = zoo.make_expert("InvertedDoublePendulum-v4")
    action, _ = expert.predict(obs, deterministic=True)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np
import scipy.linalg
import torch as th
from stable_baselines3.common.policies import BasePolicy

from sb3_rmbil.registry import Registry


class AnalyticExpert(BasePolicy):
    """A closed-form controller as an SB3 policy: ``u = clip(mean_action(obs) + noise_std * eps)``.

    Subclasses implement :meth:`mean_action` in torch (batched).

    Args:
        env_id: The Gymnasium id whose spaces the policy takes.
        noise_std: Standard deviation of the Gaussian exploration noise (``deterministic=False``, :meth:`sample`).
    """

    def __init__(self, env_id: str, noise_std: float) -> None:
        env = self._make_env(env_id)
        super().__init__(env.observation_space, env.action_space)
        self._setup(env)
        env.close()
        self.env_id = env_id
        self.noise_std = float(noise_std)

    @staticmethod
    def _make_env(env_id: str) -> gym.Env:
        return gym.make(env_id)

    def _setup(self, env: gym.Env) -> None:
        """Reads what the controller needs from the env (nothing by default)."""

    def mean_action(self, obs: th.Tensor) -> th.Tensor:
        """The controller's action for raw observations ``(batch, obs_dim)`` (before clipping)."""
        raise NotImplementedError

    def _batch_mean(self, observation: th.Tensor) -> th.Tensor:
        """The controller's actions for the batch ``_predict`` receives."""
        return self.mean_action(observation.float())

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        action = self._batch_mean(observation)
        if not deterministic:
            action = action + self.noise_std * th.randn_like(action)
        return action

    def distribution_params(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean action and noise standard deviation for one or more raw observations (numpy in, numpy out)."""
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        with th.no_grad():
            mean = self.mean_action(th.as_tensor(obs.reshape(-1, obs.shape[-1]))).numpy()
        mean = mean[0] if single else mean
        return mean, np.full_like(mean, self.noise_std)

    def sample(self, observation: np.ndarray, rng: np.random.Generator, clip: bool = True) -> np.ndarray:
        """An action with Gaussian noise drawn from ``rng`` (numpy), clipped to the action space by default."""
        mean, std = self.distribution_params(observation)
        action = mean + std * rng.standard_normal(mean.shape).astype(np.float32)
        if clip:
            action = np.clip(action, self.action_space.low, self.action_space.high)
        return action


# ------------------------------------------------------------------------------------------------------------ LQR
def _inverted_pendulum_state(obs: th.Tensor) -> th.Tensor:
    return obs  # qpos (cart, hinge) and qvel


def _inverted_double_pendulum_state(obs: th.Tensor) -> th.Tensor:
    # obs = [x, sin q1, sin q2, cos q1, cos q2, qvel (3), qfrc_constraint (3)] -> [x, q1, q2, qvel]
    angles = th.atan2(obs[..., 1:3], obs[..., 3:5])
    return th.cat([obs[..., :1], angles, obs[..., 5:8]], dim=-1)


@dataclass(frozen=True)
class _LQRTask:
    state: Callable[[th.Tensor], th.Tensor]
    q: tuple[float, ...]
    r: float


_LQR_TASKS = {
    "InvertedPendulum-v4": _LQRTask(_inverted_pendulum_state, (1.0, 10.0, 1.0, 1.0), 0.1),
    "InvertedDoublePendulum-v4": _LQRTask(_inverted_double_pendulum_state, (1.0, 100.0, 100.0, 1.0, 1.0, 1.0), 1.0),
}

#: Env IDs the LQR expert supports.
LQR_ENVS = tuple(_LQR_TASKS)


def lqr_gain(env_id: str = "InvertedPendulum-v4", q: tuple[float, ...] | None = None, r: float | None = None) -> np.ndarray:
    """Discrete-time LQR gain ``K`` (``u = -K x``, ``x = (qpos, qvel)``) at the reset equilibrium, per env step.

    Args:
        env_id: One of :data:`LQR_ENVS`.
        q: Diagonal of the state cost (None: the task's default).
        r: Weight of the action cost (None: the task's default).

    Raises:
        ValueError: For an env other than those in :data:`LQR_ENVS`.
    """
    if env_id not in _LQR_TASKS:
        raise ValueError(f"No LQR expert for {env_id!r}; supported envs are {list(LQR_ENVS)}.")
    task = _LQR_TASKS[env_id]
    q = task.q if q is None else q
    r = task.r if r is None else r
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


class LQRExpert(AnalyticExpert):
    """``u = -K x`` about upright for ``InvertedPendulum-v4`` and ``InvertedDoublePendulum-v4``.

    The state ``x`` is read from the observation (the double pendulum's angles by ``atan2`` of their sines and
    cosines). Unclipped: SB3's ``predict`` clips to the action space.

    Args:
        env_id: One of :data:`LQR_ENVS`.
        noise_std: Exploration noise (``deterministic=False``).
    """

    def __init__(self, env_id: str = "InvertedPendulum-v4", noise_std: float = 0.5) -> None:
        gain = lqr_gain(env_id)  # raises for other envs before the env is built
        super().__init__(env_id, noise_std)
        self._state = _LQR_TASKS[env_id].state
        self.register_buffer("gain", th.as_tensor(gain, dtype=th.float32))

    def mean_action(self, obs: th.Tensor) -> th.Tensor:
        return -self._state(obs) @ self.gain.T


# ------------------------------------------------------------------------------------------------- Pendulum-v1
class PendulumSwingUp(AnalyticExpert):
    """Swing-up of ``Pendulum-v1``: pump energy toward the upright's, then a PD law once ``cos(theta) > 0.85``.

    ``Pendulum-v1`` is a uniform rod (``theta_ddot = 3 g / (2 l) sin(theta) + 3 u / (m l^2)``, ``theta = 0``
    upright); its energy relative to upright is ``E = m l^2 theta_dot^2 / 6 + m g l (cos(theta) - 1) / 2``, and the
    pumping law ``u = k_e theta_dot (0 - E)`` raises it to zero.

    Args:
        noise_std: Exploration noise, in torque units (the limit is 2).
        k_energy: Gain of the pumping law.
        kp: Proportional gain of the PD law near upright.
        kd: Derivative gain of the PD law near upright.
    """

    GRAVITY, MASS, LENGTH = 10.0, 1.0, 1.0

    def __init__(self, noise_std: float = 0.4, k_energy: float = 1.0, kp: float = 10.0, kd: float = 2.0) -> None:
        super().__init__("Pendulum-v1", noise_std)
        self.k_energy, self.kp, self.kd = float(k_energy), float(kp), float(kd)

    def mean_action(self, obs: th.Tensor) -> th.Tensor:
        cos, sin, omega = obs[..., 0], obs[..., 1], obs[..., 2]
        theta = th.atan2(sin, cos)
        m, g, length = self.MASS, self.GRAVITY, self.LENGTH
        energy = m * length**2 * omega**2 / 6 + m * g * length * (cos - 1) / 2
        pump = self.k_energy * omega * (0.0 - energy)
        pump = th.where(omega.abs() > 1e-3, pump, th.ones_like(pump))  # at rest below upright: push off
        pd = -(self.kp * theta + self.kd * omega)
        return th.where(cos > 0.85, pd, pump)[..., None]


# ------------------------------------------------------------------------------------- MountainCarContinuous-v0
class MountainCarPump(AnalyticExpert):
    """Energy pumping for ``MountainCarContinuous-v0``: ``u = tanh(k v)``, pushing the way the car moves.

    Args:
        noise_std: Exploration noise (the force limit is 1).
        k: Steepness of the ``tanh`` (a large ``k`` is bang-bang: shorter episodes, more action cost).
    """

    def __init__(self, noise_std: float = 0.3, k: float = 20.0) -> None:
        super().__init__("MountainCarContinuous-v0", noise_std)
        self.k = float(k)

    def mean_action(self, obs: th.Tensor) -> th.Tensor:
        return th.tanh(self.k * obs[..., 1:2])


@dataclass(frozen=True)
class ZooTask:
    """One task of the zoo.

    Attributes:
        make: Builds the expert with its default exploration noise.
        success_on_termination: Whether ``terminated`` means success (reaching a goal) rather than failure (a fall);
            a demonstration is kept when it succeeds: it terminates if this is True, it runs to the time limit if not.
    """

    make: Callable[[], AnalyticExpert]
    success_on_termination: bool = False


#: The zoo's tasks by env id.
ZOO: Registry[ZooTask] = Registry(
    "zoo task",
    {
        "InvertedPendulum-v4": ZooTask(lambda: LQRExpert("InvertedPendulum-v4", noise_std=0.5)),
        "InvertedDoublePendulum-v4": ZooTask(lambda: LQRExpert("InvertedDoublePendulum-v4", noise_std=0.1)),
        "Pendulum-v1": ZooTask(PendulumSwingUp),
        "MountainCarContinuous-v0": ZooTask(MountainCarPump, success_on_termination=True),
    },
)


def make_expert(env_id: str) -> AnalyticExpert:
    """The zoo's expert for ``env_id``, with its default exploration noise.

    Raises:
        ValueError: For an env that is not in :data:`ZOO`, naming those that are.
    """
    return ZOO.get(env_id).make()
