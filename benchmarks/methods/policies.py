"""The imitating policy every baseline trains (appendix C.2: 4 x 320 ELU), its fixed input normalization, and its
state-dict files.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from imitation.policies.base import NormalizeFeaturesExtractor
from imitation.util import networks
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

#: Hidden layers of every imitating policy (BC, DART, GAIL's generator): appendix C.2, "4 hidden layers with 320 neurons
#: and ELU activation".
POLICY_HIDDEN: tuple[int, ...] = (320, 320, 320, 320)


POLICY_ACTIVATION: type[nn.Module] = nn.ELU


class DemoNormalizeExtractor(FlattenExtractor):
    """Flattens observations and normalizes them with fixed statistics of the training data.

    The mean and standard deviation are buffers (saved in the state dict), set once with :meth:`set_statistics` before
    training and never updated afterwards, so training and evaluation see the same transformation.

    Args:
        observation_space: The observation space.
    """

    def __init__(self, observation_space: gym.Space) -> None:
        super().__init__(observation_space)
        self.register_buffer("obs_mean", th.zeros(self.features_dim))
        self.register_buffer("obs_std", th.ones(self.features_dim))

    @th.no_grad()
    def set_statistics(self, observations: np.ndarray, min_std: float = 1e-3) -> None:
        """Sets the normalization to the mean and standard deviation of ``observations`` (``(N, obs_dim)``)."""
        obs = th.as_tensor(np.array(observations, dtype=np.float32).reshape(len(observations), -1))
        self.obs_mean.copy_(obs.mean(dim=0))
        self.obs_std.copy_(obs.std(dim=0, unbiased=False).clamp_min(min_std))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """Normalized, flattened observations."""
        return (super().forward(observations) - self.obs_mean) / self.obs_std


def policy_kwargs(normalizer: str = "demo", value_hidden: Sequence[int] = ()) -> dict[str, Any]:
    """Keyword arguments of an SB3 ``ActorCriticPolicy`` with the paper's 4 x 320 ELU policy network.

    Args:
        normalizer: ``"demo"`` (fixed statistics of the training data, :class:`DemoNormalizeExtractor`) or
            ``"running"`` (imitation's ``NormalizeFeaturesExtractor`` with a ``RunningNorm``, as imitation's tuned
            GAIL configs use for the RL generator).
        value_hidden: Hidden layers of the value network (BC and DART do not use it: ``()``).

    Raises:
        ValueError: For an unknown normalizer.
    """
    if normalizer == "demo":
        extractor: dict[str, Any] = dict(features_extractor_class=DemoNormalizeExtractor)
    elif normalizer == "running":
        extractor = dict(
            features_extractor_class=NormalizeFeaturesExtractor,
            features_extractor_kwargs=dict(normalize_class=networks.RunningNorm),
        )
    else:
        raise ValueError(f"Unknown normalizer {normalizer!r}; valid: ['demo', 'running']")
    return dict(
        net_arch=dict(pi=list(POLICY_HIDDEN), vf=[int(w) for w in value_hidden]),
        activation_fn=POLICY_ACTIVATION,
        **extractor,
    )


def make_policy(
    observation_space: gym.Space, action_space: gym.Space, normalizer: str = "demo", value_hidden: Sequence[int] = ()
) -> ActorCriticPolicy:
    """A fresh ``ActorCriticPolicy`` with :func:`policy_kwargs` (its own optimizer is never used)."""
    return ActorCriticPolicy(
        observation_space,
        action_space,
        lr_schedule=lambda _: th.finfo(th.float32).max,  # imitation's BC does the same: its own optimizer is used
        **policy_kwargs(normalizer, value_hidden),
    )


def save_policy_state(policy: nn.Module, path: str | Path) -> None:
    """Writes ``policy``'s state dict (tensors only, loadable with ``weights_only=True``)."""
    th.save({k: v.detach().clone().cpu() for k, v in policy.state_dict().items()}, path)


def load_policy_state(policy: BasePolicy, path: str | Path) -> BasePolicy:
    """Loads a state dict written by :func:`save_policy_state` into ``policy``, in evaluation mode."""
    policy.load_state_dict(th.load(path, map_location="cpu", weights_only=True))
    policy.set_training_mode(False)
    return policy
