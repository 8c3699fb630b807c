"""Goal-conditioned observations: gymnasium-robotics' ``Dict`` spaces as RMBIL's flat state (issue #17).

A goal-conditioned task observes ``{"observation", "achieved_goal", "desired_goal"}``. RMBIL's state is
``[observation, desired_goal]``:

* the Neural ODE models the physical ``observation``: the goal's dimensions are the state's last ones, and the
  vector field neither reads nor moves them (``ActuatedNeuralODE(static_dims=goal_dim)``);
* the generator and the controller, which take the whole state, are conditioned on the goal: the reference is the
  next state toward *this* goal, and ``nu = K_n (x_r - x)`` is zero on the goal's dimensions;
* ``achieved_goal`` is a function of the observation in these tasks (the gripper's or the block's position, the
  point's position) and is not used.

:class:`GoalConditionedPolicy` puts the flat policy behind the env's ``Dict`` space, so ``predict`` takes the env's
observations. The paper names multi-task imitation (its context ``s^k``) as future work; this is that context.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from imitation.data import types
from stable_baselines3.common.policies import BasePolicy

from sb3_rmbil.policies import FiniteObservationPolicy
from sb3_rmbil.save_util import box_from_json, box_to_json

#: The keys of a goal-conditioned observation, in gymnasium-robotics' order.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
#: The keys that make RMBIL's state, in its order.
STATE_KEYS = ("observation", "desired_goal")


def check_goal_space(space: spaces.Space) -> spaces.Dict:
    """Returns ``space`` if it is a goal-conditioned ``Dict`` of 1-D ``Box`` spaces.

    Raises:
        TypeError: For another ``Dict`` (naming the keys expected) or a sub-space that is not a 1-D ``Box``.
    """
    if not isinstance(space, spaces.Dict) or set(space.spaces) != set(GOAL_KEYS):
        keys = sorted(space.spaces) if isinstance(space, spaces.Dict) else type(space).__name__
        raise TypeError(
            f"RMBIL takes a 1-D Box observation space or a goal-conditioned Dict with keys {list(GOAL_KEYS)} "
            f"(gymnasium-robotics), got {keys}. Flatten other Dict spaces (gymnasium.wrappers.FlattenObservation)."
        )
    for key in GOAL_KEYS:
        sub = space[key]
        if not isinstance(sub, spaces.Box) or len(sub.shape) != 1:
            raise TypeError(f"The {key!r} space of a goal-conditioned observation must be a 1-D Box, got {sub}.")
    return space


def goal_dim(space: spaces.Dict) -> int:
    """Size of the goal: the number of static dimensions at the end of the flat state."""
    return int(space["desired_goal"].shape[0])


def flat_space(space: spaces.Dict) -> spaces.Box:
    """The ``Box`` of the flat state ``[observation, desired_goal]``."""
    subs = [space[key] for key in STATE_KEYS]
    low = np.concatenate([s.low for s in subs]).astype(np.float32)
    high = np.concatenate([s.high for s in subs]).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def flatten(obs: Mapping[str, Any] | types.DictObs) -> np.ndarray:
    """``[observation, desired_goal]`` along the last axis (one observation or a batch, a dict or a ``DictObs``)."""
    return np.concatenate([np.asarray(obs.get(key), dtype=np.float32) for key in STATE_KEYS], axis=-1)


def infer_goal_space(traj: types.Trajectory) -> spaces.Dict:
    """An unbounded goal-conditioned ``Dict`` space with the dimensions of ``traj``'s ``DictObs``.

    Raises:
        TypeError: If the observation keys are not :data:`GOAL_KEYS`.
    """
    obs = traj.obs
    keys = set(obs.keys())
    if keys != set(GOAL_KEYS):
        raise TypeError(
            f"Dict observations must have the goal-conditioned keys {list(GOAL_KEYS)}, got {sorted(keys)}. Flatten "
            "other dict observations before imitation."
        )
    return spaces.Dict(
        {key: spaces.Box(-np.inf, np.inf, (np.asarray(obs.get(key)).shape[-1],), np.float32) for key in GOAL_KEYS}
    )


def flatten_demonstrations(
    demonstrations: Sequence[types.Trajectory], goal_space: spaces.Dict | None, flat_model: bool
) -> tuple[Sequence[types.Trajectory], spaces.Dict | None]:
    """The demonstrations with flat observations, and the goal-conditioned space they come from (None if flat).

    Args:
        demonstrations: Trajectories, with ``DictObs`` observations or flat ones.
        goal_space: The model's goal-conditioned space, or None (inferred from ``DictObs`` data).
        flat_model: The model was built for flat observations (a ``Box`` space).

    Raises:
        TypeError: For ``DictObs`` data given to a flat model, flat data given to a goal-conditioned one, or data
            that mixes both.
    """
    if isinstance(demonstrations, types.Trajectory) or not isinstance(demonstrations, Sequence):
        return demonstrations, goal_space  # validate_demonstrations says what is wrong
    is_dict = [isinstance(t, types.Trajectory) and isinstance(t.obs, types.DictObs) for t in demonstrations]
    if not any(is_dict):
        if goal_space is not None and demonstrations:
            raise TypeError(
                "This RMBIL takes goal-conditioned Dict observations; pass trajectories whose obs are imitation "
                "DictObs with keys " + str(list(GOAL_KEYS)) + "."
            )
        return demonstrations, goal_space
    if not all(is_dict):
        raise TypeError("Some demonstrations have DictObs observations and some flat ones: pass one kind.")
    if flat_model and goal_space is None:
        raise TypeError(
            "This RMBIL was built for a flat Box observation space, but the demonstrations have DictObs observations: "
            "build it with the env's Dict observation space (or without spaces) to imitate a goal-conditioned task."
        )
    space = goal_space if goal_space is not None else infer_goal_space(demonstrations[0])
    flat = []
    for traj in demonstrations:
        if set(traj.obs.keys()) != set(GOAL_KEYS):
            raise TypeError(f"Dict observations must have the keys {list(GOAL_KEYS)}, got {sorted(traj.obs.keys())}.")
        for key in GOAL_KEYS:
            dims = np.asarray(traj.obs.get(key)).shape[-1]
            if dims != space[key].shape[0]:
                raise ValueError(
                    f"A demonstration's {key!r} has {dims} dimensions; the goal-conditioned space has "
                    f"{space[key].shape[0]}."
                )
        flat.append(_with_obs(traj, flatten(traj.obs)))
    return flat, space


def _with_obs(traj: types.Trajectory, obs: np.ndarray) -> types.Trajectory:
    if isinstance(traj, types.TrajectoryWithRew):
        return types.TrajectoryWithRew(obs=obs, acts=traj.acts, infos=traj.infos, terminal=traj.terminal, rews=traj.rews)
    return types.Trajectory(obs=obs, acts=traj.acts, infos=traj.infos, terminal=traj.terminal)


def space_to_json(space: spaces.Dict) -> dict[str, Any]:
    """The goal-conditioned space as JSON (one ``Box`` per key)."""
    return {key: box_to_json(space[key]) for key in GOAL_KEYS}


def space_from_json(data: Mapping[str, Any]) -> spaces.Dict:
    """Inverse of :func:`space_to_json`."""
    return spaces.Dict({key: box_from_json(data[key]) for key in GOAL_KEYS})


class GoalConditionedPolicy(FiniteObservationPolicy):
    """A flat policy behind a goal-conditioned ``Dict`` observation space.

    ``predict`` takes the env's dict observations (one, or a batch from a ``VecEnv``), flattens them to
    ``[observation, desired_goal]`` and runs the flat policy; ``gain`` is the flat policy's (RMBIL's).

    Args:
        observation_space: The goal-conditioned ``Dict`` space.
        flat_policy: The policy on the flat state: :class:`~sb3_rmbil.policies.RMBILPolicy` or the ensemble's, or any
            SB3 policy trained on that state (the benchmark harness puts its BC and DART policies here).
    """

    def __init__(self, observation_space: spaces.Dict, flat_policy: BasePolicy) -> None:
        super().__init__(check_goal_space(observation_space), flat_policy.action_space)
        self.flat_policy = flat_policy

    @property
    def gain(self) -> Any:
        """``K_n`` of the flat policy. Settable."""
        return self.flat_policy.gain

    @gain.setter
    def gain(self, value: Any) -> None:
        self.flat_policy.gain = value

    @property
    def outer_loop(self) -> str:
        """The flat policy's outer loop (RMBIL's, :data:`sb3_rmbil.policies.OUTER_LOOPS`). Settable."""
        return self.flat_policy.outer_loop

    @outer_loop.setter
    def outer_loop(self, value: str) -> None:
        self.flat_policy.outer_loop = value

    @property
    def position_dims(self) -> Any:
        """The flat policy's position dims (indices into ``[observation, desired_goal]``). Settable."""
        return self.flat_policy.position_dims

    @position_dims.setter
    def position_dims(self, value: Any) -> None:
        self.flat_policy.position_dims = value

    @property
    def carries_state(self) -> bool:
        """Whether the flat policy carries a state between steps (RMBIL's ``"trajectory"`` and ``"kinematic"``
        loops)."""
        return bool(getattr(self.flat_policy, "carries_state", False))

    def predict(
        self,
        observation: Any,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict`` on dict observations; raises ``ValueError`` for a value with NaN or inf, ``TypeError``
        for an observation that is not a dict."""
        if not isinstance(observation, Mapping):
            raise TypeError(f"This policy takes the env's dict observations with keys {list(GOAL_KEYS)}.")
        return super().predict(observation, state, episode_start, deterministic)

    @staticmethod
    def _flat(observation: Any) -> torch.Tensor:
        return torch.cat([observation[key].float() for key in STATE_KEYS], dim=-1)

    def _step(
        self,
        observation: Any,
        previous: tuple[torch.Tensor, ...] | None,
        starts: torch.Tensor | None,
        deterministic: bool,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        return self.flat_policy._step(self._flat(observation), previous, starts, deterministic)

    def _predict(self, observation: Any, deterministic: bool = False) -> torch.Tensor:
        return self.flat_policy._predict(self._flat(observation), deterministic)

    def forward(self, observation: Any, deterministic: bool = False) -> torch.Tensor:
        return self._predict(observation, deterministic)
