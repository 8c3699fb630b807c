"""The imitating policy every baseline trains (appendix C.2: 4 x 320 ELU), its fixed input normalization, and its
state-dict files.
"""

from __future__ import annotations

import copy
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

from sb3_rmbil import goals
from sb3_rmbil.normalization import Normalizer
from sb3_rmbil.registry import Registry

#: Hidden layers of every imitating policy (BC, DART, GAIL's generator): appendix C.2, "4 hidden layers with 320 neurons
#: and ELU activation".
POLICY_HIDDEN: tuple[int, ...] = (320, 320, 320, 320)


POLICY_ACTIVATION: type[nn.Module] = nn.ELU


class DemoNormalizeExtractor(FlattenExtractor):
    """Flattens observations and normalizes them with fixed statistics of the training data.

    The statistics are a :class:`sb3_rmbil.normalization.Normalizer` (buffers, saved in the state dict), set once with
    :meth:`set_statistics` before training and never updated afterwards, so training and evaluation see the same
    transformation, as RMBIL's own networks do.

    Args:
        observation_space: The observation space.
    """

    def __init__(self, observation_space: gym.Space) -> None:
        super().__init__(observation_space)
        self.normalizer = Normalizer(self.features_dim)

    def set_statistics(self, observations: np.ndarray) -> None:
        """Sets the normalization to the mean and standard deviation of ``observations`` (``(N, obs_dim)``)."""
        self.normalizer.fit(th.as_tensor(np.array(observations, dtype=np.float32).reshape(len(observations), -1)))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """Normalized, flattened observations."""
        return self.normalizer(super().forward(observations))


#: Input normalizations of the imitating policy, by name (keyword arguments of ``ActorCriticPolicy``).
NORMALIZERS: Registry[dict[str, Any]] = Registry(
    "normalizer",
    {
        # Fixed statistics of the training data (BC, DART).
        "demo": dict(features_extractor_class=DemoNormalizeExtractor),
        # None: the raw observations (BC, DART; for data whose spread is far below the states met at evaluation).
        "none": dict(features_extractor_class=FlattenExtractor),
        # imitation's running normalization, as its tuned GAIL configs use for the RL generator.
        "running": dict(
            features_extractor_class=NormalizeFeaturesExtractor,
            features_extractor_kwargs=dict(normalize_class=networks.RunningNorm),
        ),
    },
)


def policy_kwargs(normalizer: str = "demo", value_hidden: Sequence[int] = ()) -> dict[str, Any]:
    """Keyword arguments of an SB3 ``ActorCriticPolicy`` with the paper's 4 x 320 ELU policy network.

    Args:
        normalizer: A name of :data:`NORMALIZERS`.
        value_hidden: Hidden layers of the value network (BC and DART do not use it: ``()``).

    Raises:
        ValueError: For an unknown normalizer.
    """
    return dict(
        net_arch=dict(pi=list(POLICY_HIDDEN), vf=[int(w) for w in value_hidden]),
        activation_fn=POLICY_ACTIVATION,
        **copy.deepcopy(NORMALIZERS.get(normalizer)),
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


class EnsemblePolicy(BasePolicy):
    """The mean deterministic action of several policies of the same spaces (an ensemble of BC fits).

    Args:
        members: The policies; their ``_predict(obs, deterministic=True)`` actions are averaged.

    Raises:
        ValueError: For no members.
    """

    def __init__(self, members: Sequence[BasePolicy]) -> None:
        if not members:
            raise ValueError("an ensemble needs at least one member policy.")
        super().__init__(members[0].observation_space, members[0].action_space)
        self.members = nn.ModuleList(members)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return th.stack([m._predict(observation, deterministic=True) for m in self.members]).mean(dim=0)


def behind_space(policy: BasePolicy, observation_space: gym.Space) -> BasePolicy:
    """``policy`` as it acts in an env of ``observation_space``: a policy trained on the flat goal-conditioned state
    ``[observation, desired_goal]`` is put behind a goal-conditioned ``Dict`` space
    (:class:`sb3_rmbil.goals.GoalConditionedPolicy`, whose ``predict`` takes the env's dict observations); a policy of
    a ``Box`` space is returned as it is."""
    if isinstance(observation_space, gym.spaces.Dict):
        return goals.GoalConditionedPolicy(observation_space, policy)
    return policy


def flat_part(policy: BasePolicy) -> BasePolicy:
    """The policy on the flat state inside :func:`behind_space`'s wrapper (``policy`` itself when not wrapped)."""
    return policy.flat_policy if isinstance(policy, goals.GoalConditionedPolicy) else policy


def make_ensemble(
    observation_space: gym.Space, action_space: gym.Space, n_members: int, normalizer: str = "demo"
) -> EnsemblePolicy:
    """An :class:`EnsemblePolicy` of ``n_members`` fresh :func:`make_policy` policies (to load a saved state into)."""
    return EnsemblePolicy([make_policy(observation_space, action_space, normalizer) for _ in range(n_members)])


def save_policy_state(policy: nn.Module, path: str | Path) -> None:
    """Writes ``policy``'s state dict (tensors only, loadable with ``weights_only=True``)."""
    th.save({k: v.detach().clone().cpu() for k, v in policy.state_dict().items()}, path)


def read_policy_state(path: str | Path) -> dict[str, th.Tensor]:
    """The state dict written by :func:`save_policy_state` (tensors only, read with ``weights_only=True``)."""
    return th.load(path, map_location="cpu", weights_only=True)


def load_policy_state(policy: BasePolicy, path_or_state: str | Path | dict[str, th.Tensor]) -> BasePolicy:
    """Loads a state dict written by :func:`save_policy_state` (a path, or what :func:`read_policy_state` read) into
    ``policy``, in evaluation mode."""
    state = path_or_state if isinstance(path_or_state, dict) else read_policy_state(path_or_state)
    policy.load_state_dict(state)
    policy.set_training_mode(False)
    return policy
