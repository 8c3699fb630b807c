"""Shipped TRPO experts for the MuJoCo v4 benchmarks, loadable without unpickling.

Each expert is two small files under ``sb3_rmbil/data/experts/``:

* ``<env_id>.pt``: a flat ``dict[str, torch.Tensor]`` (policy weights, Gaussian ``log_std`` and the VecNormalize
  observation mean/variance), read with ``torch.load(..., weights_only=True)``;
* ``<env_id>.json``: metadata (network shape, activation, observation/action spaces, VecNormalize ``clip_obs`` and
  ``epsilon``, and how the expert was trained).

:func:`load` returns an :class:`ExpertPolicy`, an SB3 :class:`~stable_baselines3.common.policies.BasePolicy` that
takes **raw** environment observations (the VecNormalize statistics are folded in) and whose
:meth:`~stable_baselines3.common.policies.BasePolicy.predict` has SB3's signature.

Example::

    import gymnasium as gym
    from sb3_rmbil import experts

    policy = experts.load("Hopper-v4")
    env = gym.make("Hopper-v4")
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs, deterministic=True)
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from sb3_rmbil import goal_tasks
from sb3_rmbil.networks import ACTIVATIONS
from sb3_rmbil.save_util import box_from_json
from sb3_rmbil.zoo import ZOO, AnalyticExpert, make_expert

EXPERTS_DIR = Path(__file__).resolve().parent / "data" / "experts"
"""Folder holding the shipped expert files."""

FORMAT_VERSION = 1


def _scan_registry() -> dict[str, Path]:
    """Map each env id with a shipped expert to its ``.pt`` file."""
    if not EXPERTS_DIR.is_dir():
        return {}
    return {p.stem: p for p in sorted(EXPERTS_DIR.glob("*.pt")) if p.with_suffix(".json").is_file()}  # both files required


EXPERTS: dict[str, Path] = _scan_registry()
"""Registry of shipped experts: env id -> weights file (the metadata is the ``.json`` beside it)."""


def shipped_envs() -> list[str]:
    """Env ids that have an expert: a shipped TRPO expert, an analytic one of :mod:`sb3_rmbil.zoo`, or a scripted one
    of :mod:`sb3_rmbil.goal_tasks` (those need gymnasium-robotics).

    Returns:
        Sorted list of env ids.
    """
    return sorted({*EXPERTS, *ZOO, *goal_tasks.GOAL_TASKS})


class ExpertPolicy(BasePolicy):
    """Gaussian MLP policy with the VecNormalize observation normalisation folded in.

    Mirrors SB3's ``ActorCriticPolicy`` actor for a ``Box`` action space: ``obs -> normalise -> policy_net ->
    action_net`` gives the Gaussian mean, ``exp(log_std)`` its (state-independent) standard deviation.

    Args:
        observation_space: Raw observation space of the environment.
        action_space: Action space of the environment.
        net_arch: Hidden layer sizes of the policy network.
        activation: Name of the activation (``"Tanh"``, ``"ReLU"``, ...).
        clip_obs: VecNormalize's ``clip_obs``.
        epsilon: VecNormalize's ``epsilon``.
        generator: Optional torch generator used by ``predict(..., deterministic=False)``; see
            :meth:`set_generator`.
    """

    def __init__(
        self,
        observation_space: gym.spaces.Box,
        action_space: gym.spaces.Box,
        net_arch: list[int],
        activation: str = "Tanh",
        clip_obs: float = 10.0,
        epsilon: float = 1e-8,
        generator: th.Generator | None = None,
    ) -> None:
        super().__init__(observation_space, action_space, squash_output=False)
        self.net_arch = list(net_arch)
        self.activation = activation
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        obs_dim = int(np.prod(observation_space.shape))
        act_dim = int(np.prod(action_space.shape))
        layers: list[nn.Module] = []
        last = obs_dim
        for size in self.net_arch:
            layers += [nn.Linear(last, size), ACTIVATIONS.get(activation.lower())()]
            last = size
        self.policy_net = nn.Sequential(*layers)
        self.action_net = nn.Linear(last, act_dim)
        self.log_std = nn.Parameter(th.zeros(act_dim))
        # float64 like VecNormalize's RunningMeanStd, so normalisation matches SB3's pipeline bit for bit.
        self.register_buffer("obs_mean", th.zeros(obs_dim, dtype=th.float64))
        self.register_buffer("obs_var", th.ones(obs_dim, dtype=th.float64))
        self.generator = generator

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(net_arch=self.net_arch, activation=self.activation, clip_obs=self.clip_obs, epsilon=self.epsilon)
        return data

    def set_generator(self, generator: th.Generator | None) -> None:
        """Use ``generator`` for the Gaussian noise of ``predict(..., deterministic=False)``.

        Args:
            generator: A CPU ``torch.Generator`` (``None``: torch's global generator).
        """
        self.generator = generator

    def normalize_obs(self, obs: th.Tensor) -> th.Tensor:
        """Apply VecNormalize's observation normalisation.

        Args:
            obs: Raw observations, shape ``(batch, obs_dim)``.

        Returns:
            Normalised float32 observations.
        """
        obs = obs.to(th.float64).reshape(obs.shape[0], -1)
        normed = (obs - self.obs_mean) / th.sqrt(self.obs_var + self.epsilon)
        return th.clamp(normed, -self.clip_obs, self.clip_obs).float()

    def mean_and_std(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Gaussian parameters of the (pre-clipping) action distribution.

        Args:
            obs: Raw observations, shape ``(batch, obs_dim)``.

        Returns:
            ``(mean, std)``, each of shape ``(batch, act_dim)``.
        """
        mean = self.action_net(self.policy_net(self.normalize_obs(obs)))
        return mean, th.exp(self.log_std).expand_as(mean)

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """Unclipped actions for raw observations (see :meth:`_predict`)."""
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        mean, std = self.mean_and_std(observation)
        if deterministic:
            return mean
        noise = th.randn(mean.shape, generator=self.generator, dtype=mean.dtype, device=mean.device)
        return mean + std * noise

    def distribution_params(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Numpy version of :meth:`mean_and_std` for one or a batch of raw observations.

        Args:
            observation: Raw observation(s), shape ``(obs_dim,)`` or ``(batch, obs_dim)``.

        Returns:
            ``(mean, std)`` with the batch dimension of ``observation`` (dropped for a single observation).
        """
        obs = np.asarray(observation)
        single = obs.ndim == len(self.observation_space.shape)
        with th.no_grad():
            mean, std = self.mean_and_std(th.as_tensor(obs.reshape(-1, *self.observation_space.shape)))
        mean_np, std_np = mean.numpy(), std.numpy()
        return (mean_np[0], std_np[0]) if single else (mean_np, std_np)

    def sample(self, observation: np.ndarray, rng: np.random.Generator | th.Generator, clip: bool = True) -> np.ndarray:
        """Sample actions from the expert's Gaussian with an explicit random generator.

        Args:
            observation: Raw observation(s), shape ``(obs_dim,)`` or ``(batch, obs_dim)``.
            rng: ``np.random.Generator`` (noise drawn with ``standard_normal`` in float32) or ``torch.Generator``.
            clip: Clip to the action space, as SB3's ``predict`` does (the clipped action is the one executed).

        Returns:
            Actions with the batch dimension of ``observation``.
        """
        mean, std = self.distribution_params(observation)
        if isinstance(rng, np.random.Generator):
            noise = rng.standard_normal(mean.shape, dtype=np.float32)
        else:
            noise = th.randn(mean.shape, generator=rng, dtype=th.float32).numpy()
        action = mean + std * noise
        if clip:
            action = np.clip(action, self.action_space.low, self.action_space.high)
        return action


def _paths(env_id: str) -> tuple[Path, Path]:
    weights = EXPERTS.get(env_id)
    if weights is None:
        raise ValueError(f"No shipped expert for {env_id!r}; shipped experts: {shipped_envs()}")
    return weights, weights.with_suffix(".json")


def metadata(env_id: str) -> dict[str, Any]:
    """Metadata of a shipped expert (architecture, spaces, training run info).

    Args:
        env_id: Gymnasium id, e.g. ``"Hopper-v4"``.

    Returns:
        The parsed JSON metadata.

    Raises:
        ValueError: If no expert is shipped for ``env_id``.
    """
    _, meta_path = _paths(env_id)
    with open(meta_path) as f:
        return json.load(f)


def load_from_files(weights_path: str | os.PathLike, metadata_path: str | os.PathLike) -> ExpertPolicy:
    """Build an :class:`ExpertPolicy` from a weights file and its JSON metadata.

    The weights are read with ``torch.load(..., weights_only=True)``: a file holding arbitrary pickled objects is
    rejected (``pickle.UnpicklingError``) instead of being executed.

    Args:
        weights_path: ``.pt`` file with a flat ``dict[str, Tensor]``.
        metadata_path: The matching ``.json``.

    Returns:
        The policy, in evaluation mode, on CPU.
    """
    with open(metadata_path) as f:
        meta = json.load(f)
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"Unsupported expert format {meta.get('format_version')!r} in {metadata_path}")
    state_dict = th.load(weights_path, map_location="cpu", weights_only=True)
    if not isinstance(state_dict, dict) or not all(isinstance(v, th.Tensor) for v in state_dict.values()):
        raise ValueError(f"{weights_path} is not a flat dict of tensors")
    policy = ExpertPolicy(
        box_from_json(meta["observation_space"]),
        box_from_json(meta["action_space"]),
        net_arch=meta["net_arch"],
        activation=meta["activation"],
        clip_obs=meta["clip_obs"],
        epsilon=meta["epsilon"],
    )
    policy.load_state_dict(state_dict, strict=True)
    policy.set_training_mode(False)
    return policy


def load(env_id: str, generator: th.Generator | None = None) -> ExpertPolicy | AnalyticExpert | goal_tasks.ScriptedGoalExpert:
    """Load the expert for ``env_id``: its shipped TRPO expert, the zoo's analytic one (:mod:`sb3_rmbil.zoo`) or a
    goal-conditioned task's scripted one (:mod:`sb3_rmbil.goal_tasks`).

    Args:
        env_id: Gymnasium id, one of :func:`shipped_envs`.
        generator: Optional torch generator for ``predict(..., deterministic=False)`` (TRPO experts only; an
            analytic expert draws from torch's global generator, or from the ``rng`` given to its ``sample``).

    Returns:
        An :class:`ExpertPolicy`, :class:`~sb3_rmbil.zoo.AnalyticExpert` or
        :class:`~sb3_rmbil.goal_tasks.ScriptedGoalExpert`, taking raw observations.

    Raises:
        ValueError: If there is no expert for ``env_id``.
    """
    if env_id in ZOO and env_id not in EXPERTS:
        return make_expert(env_id)
    if env_id in goal_tasks.GOAL_TASKS:
        return goal_tasks.make_expert(env_id)
    weights, meta = _paths(env_id)
    policy = load_from_files(weights, meta)
    policy.set_generator(generator)
    return policy
