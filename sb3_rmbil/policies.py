"""The policy used at inference (paper Fig. 1-(d)): the CVAE decoder proposes a reference, the NDI controller tracks it.

``u = pi'_phi(K_n (x_r - x_t), x_t)`` with ``x_r = decoder(z, x_t)``, ``z = 0`` when deterministic or ``z ~ N(0, I)``
otherwise. No ODE is solved in the control loop, and the gain ``K_n`` can be changed at any time.

How ``K_n`` enters is the policy's outer loop (:data:`OUTER_LOOPS`):

* ``"error"`` (the paper's Eq. (5), the default): ``nu = K_n (x_r - x_t)``. The reference is the proposed *next*
  state, so ``x_r - x_t`` is one demonstrated step and ``K_n`` scales the step the controller is asked for: the
  controller is trained at one gain, and another gain asks it for steps it never saw.
* ``"trajectory"`` (beyond the paper, issue #15): the feed-forward law of Eq. (6), ``nu = x_r' + K_n (x_r - x)``, in
  discrete time. The policy keeps the reference ``r_t`` it proposed at the last step (SB3's recurrent ``state``), and
  asks the controller, at its training gain, for the next state ``r_{t+1} + exp(-K_n) (x_t - r_t)`` with
  ``r_{t+1} = decoder(z, x_t)``. On the data (``x_t = r_t``) that is the demonstrated step whatever ``K_n``; an error
  to the reference decays as ``exp(-K_n)`` per sample, so ``K_n`` is a rate per sample: 10 is deadbeat (the
  ``"error"`` loop at its training gain), 1 removes 63 % of an error per step, 0.1 about 10 %.
* ``"kinematic"`` (beyond the paper, issue #15): the ``"trajectory"`` loop on the **positions** alone, a cascade.
  The error ``x_t - r_t`` is carried, decaying as ``exp(-K_n)`` per sample, only in the dims named by
  :attr:`RMBILPolicy.position_dims`; the velocities (and every other dim) are asked for the proposal itself, as the
  ``"error"`` loop at its training gain asks. So ``K_n`` sets how fast a position error is removed, while the
  controller keeps tracking the demonstrated motion; on Hopper the ``"trajectory"`` loop at 0.1 carried the
  velocity errors too, and fell. ``sb3_rmbil.envs.position_dims(env_id)`` gives the dims of the envs this project
  ships demonstrations for.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy

from sb3_rmbil.controller import NDIController
from sb3_rmbil.generator import Generator
from sb3_rmbil.normalization import Normalizer
from sb3_rmbil.registry import Registry

#: How ``K_n`` enters the policy (module docstring): name -> what it does.
OUTER_LOOPS: Registry[str] = Registry(
    "outer loop",
    {
        "error": "nu = K_n (x_r - x_t), x_r the proposed next state (Eq. (5)); stateless",
        "trajectory": "the reference carried between steps, its error decaying as exp(-K_n) per sample; stateful",
        "kinematic": "the trajectory loop on the position dims only (policy.position_dims); stateful",
    },
)

#: The outer loops that carry the last reference in SB3's recurrent ``state``.
STATEFUL_LOOPS = ("trajectory", "kinematic")


def check_position_dims(position_dims: Sequence[int], state_dim: int) -> tuple[int, ...]:
    """Validates the indices of the state's position dims (for the ``"kinematic"`` outer loop).

    Raises:
        ValueError: If they are empty, repeat, or are not integers in ``[0, state_dim)``.
    """
    dims = tuple(position_dims)
    if not dims or any(isinstance(d, bool) or not isinstance(d, (int, np.integer)) for d in dims):
        raise ValueError(
            f"position_dims must be a non-empty sequence of state indices, e.g. (0, 1, 2, 3, 4) for Hopper-v4 "
            f"(sb3_rmbil.envs.position_dims gives them for the shipped envs), got {position_dims!r}."
        )
    dims = tuple(int(d) for d in dims)
    if len(set(dims)) != len(dims) or min(dims) < 0 or max(dims) >= state_dim:
        raise ValueError(
            f"position_dims must be distinct indices in [0, {state_dim}) (the state has {state_dim} dims), "
            f"got {position_dims!r}."
        )
    return dims


def check_gain(gain: float | Sequence[float] | np.ndarray, state_dim: int) -> torch.Tensor:
    """Validates ``K_n``: a positive scalar, or one positive value per state dimension (a diagonal ``K_n``).

    Raises:
        ValueError: If a value is not finite and > 0, or the length does not match the state.
    """
    g = torch.as_tensor(np.asarray(gain, dtype=np.float32))
    if g.ndim > 1 or (g.ndim == 1 and g.shape[0] != state_dim):
        raise ValueError(
            f"K_n must be a scalar or have one value per state dimension ({state_dim}), got shape {tuple(g.shape)}."
        )
    if not bool(torch.all(torch.isfinite(g) & (g > 0))):
        raise ValueError(f"K_n must be > 0 (the paper trains with 0.1 and evaluates 0.1, 1 and 10), got {gain}.")
    return g


class FiniteObservationPolicy(BasePolicy):
    """An SB3 ``BasePolicy`` whose ``predict`` refuses observations with NaN or inf (they would give NaN actions).

    A subclass that :attr:`carries_state` implements :meth:`_step`; its ``predict`` then takes and returns SB3's
    recurrent ``state`` (a tuple of arrays, one row per observation), reset where ``episode_start`` is set, as
    ``evaluate_policy`` and imitation's ``rollout`` pass them.
    """

    @property
    def carries_state(self) -> bool:
        """Whether ``predict`` needs the ``state`` it returned at the last step (False: SB3's stateless predict)."""
        return False

    def _step(
        self,
        observation: Any,
        previous: tuple[torch.Tensor, ...] | None,
        starts: torch.Tensor | None,
        deterministic: bool,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        """``(actions, state)`` from the last step's ``state`` (None at an episode's start; ``starts`` marks the
        rows that start one). Implemented by the policies that :attr:`carry state <carries_state>`."""
        raise NotImplementedError

    def set_training_mode(self, mode: bool) -> None:
        """Sets the train/eval flag of every submodule whose flag differs (SB3's ``predict`` calls this every step).

        ``nn.Module.train`` re-sets the flag of every submodule through ``nn.Module.__setattr__``; with the generator
        and the controller that was a third of a ``predict`` on one observation.
        """
        for module in self.modules():
            if module.training != mode:
                module.training = mode

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict``; raises ``ValueError`` for an observation with NaN or inf."""
        values = observation.values() if isinstance(observation, Mapping) else [observation]
        if not all(np.all(np.isfinite(np.asarray(v))) for v in values):
            raise ValueError("The observation holds NaN or inf; RMBIL's policy would return NaN actions.")
        if not self.carries_state:
            return super().predict(observation, state, episode_start, deterministic)
        self._check_state_is_passed(state, episode_start)
        # SB3's BasePolicy.predict, with the state going through _step.
        self.set_training_mode(False)
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        previous = None
        if state is not None:
            previous = tuple(torch.as_tensor(np.asarray(s), dtype=torch.float32, device=self.device) for s in state)
        starts = None
        if episode_start is not None:
            starts = torch.as_tensor(np.asarray(episode_start, dtype=bool), device=self.device).reshape(-1)
        with torch.no_grad():
            actions, next_state = self._step(obs_tensor, previous, starts, deterministic)
        actions = actions.cpu().numpy().reshape((-1, *self.action_space.shape))
        actions = np.clip(actions, self.action_space.low, self.action_space.high)
        if not vectorized_env:
            actions = actions.squeeze(axis=0)
        return actions, tuple(s.cpu().numpy() for s in next_state)

    def _check_state_is_passed(self, state: tuple[np.ndarray, ...] | None, episode_start: np.ndarray | None) -> None:
        """Warns once when a stateful policy gets no state twice in a row outside an episode's start: each such step
        acts as at a start (for RMBIL's trajectory loop, the ``"error"`` loop at its training gain whatever ``K_n``)."""
        if state is not None or (episode_start is not None and bool(np.all(episode_start))):
            self._stateless_calls = 0
            return
        self._stateless_calls = getattr(self, "_stateless_calls", 0) + 1
        if self._stateless_calls == 2:
            warnings.warn(
                "This policy carries a state between steps and got none twice in a row, so each step acts as at an "
                "episode's start. Pass back the state that predict returns: "
                "action, state = policy.predict(obs, state=state, episode_start=done).",
                UserWarning,
                stacklevel=3,
            )


class RMBILPolicy(FiniteObservationPolicy):
    """An SB3 policy running the RMBIL inference pipeline on raw observations.

    It works with ``imitation.data.rollout.rollout``, SB3's ``evaluate_policy`` and ``predict(obs, state,
    episode_start, deterministic)``; actions are clipped to the action space by ``predict``.

    Args:
        observation_space: A 1-D ``Box``.
        action_space: A 1-D ``Box``.
        controller: The trained (robust) NDI controller.
        generator: The trained CVAE (only its decoder is used), a :class:`~sb3_rmbil.generator.ReachableGenerator`,
            or a :class:`~sb3_rmbil.generator.CVAEEnsemble` (the mean of its members' references).
        obs_normalizer: State normalization.
        act_normalizer: Action normalization.
        gain: ``K_n`` at inference, scalar or per state dimension.
        outer_loop: How ``K_n`` enters (:data:`OUTER_LOOPS`): ``"error"`` (Eq. (5)), ``"trajectory"`` (the
            feed-forward law; ``predict`` then carries the last reference in SB3's ``state``, see the module) or
            ``"kinematic"`` (the same on ``position_dims`` only).
        position_dims: Indices of the state's position dims, which the ``"kinematic"`` loop needs (e.g.
            ``sb3_rmbil.envs.position_dims("Hopper-v4")``); None when unknown.

    Raises:
        ValueError: For a bad gain or ``position_dims``, or ``outer_loop="kinematic"`` without ``position_dims``.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        controller: NDIController,
        generator: Generator,
        obs_normalizer: Normalizer,
        act_normalizer: Normalizer,
        gain: float | Sequence[float] = 0.1,
        outer_loop: str = "error",
        position_dims: Sequence[int] | None = None,
    ) -> None:
        super().__init__(observation_space, action_space)
        self.controller = controller
        self.generator = generator
        self.obs_normalizer = obs_normalizer
        self.act_normalizer = act_normalizer
        self.register_buffer("_gain", check_gain(gain, observation_space.shape[0]))
        self.register_buffer("_carried", torch.ones(observation_space.shape[0]), persistent=False)
        self._position_dims: tuple[int, ...] | None = None
        self._outer_loop = "error"
        self.position_dims = position_dims
        self.outer_loop = outer_loop

    @property
    def gain(self) -> float | np.ndarray:
        """``K_n`` used at inference. Settable: ``policy.gain = 10.0``."""
        g = self._gain.cpu().numpy()
        return float(g) if g.ndim == 0 else g

    @gain.setter
    def gain(self, value: float | Sequence[float]) -> None:
        self._gain = check_gain(value, self.observation_space.shape[0]).to(self._gain.device)

    @property
    def outer_loop(self) -> str:
        """How ``K_n`` enters (:data:`OUTER_LOOPS`). Settable: ``policy.outer_loop = "trajectory"``."""
        return self._outer_loop

    @outer_loop.setter
    def outer_loop(self, value: str) -> None:
        OUTER_LOOPS.check(value)
        if value == "kinematic" and self._position_dims is None:
            raise ValueError(
                "outer_loop='kinematic' carries the errors of the position dims only: set policy.position_dims first "
                "(the state indices that are positions; sb3_rmbil.envs.position_dims(env_id) gives them for the "
                "shipped envs, e.g. (0, 1, 2, 3, 4) for Hopper-v4)."
            )
        self._outer_loop = value
        self._update_carried()

    @property
    def position_dims(self) -> tuple[int, ...] | None:
        """Indices of the state's position dims (the ``"kinematic"`` loop's), or None. Settable."""
        return self._position_dims

    @position_dims.setter
    def position_dims(self, value: Sequence[int] | None) -> None:
        if value is None and self._outer_loop == "kinematic":
            raise ValueError("The 'kinematic' outer loop needs position_dims: set policy.outer_loop to another loop first.")
        self._position_dims = None if value is None else check_position_dims(value, self.observation_space.shape[0])
        self._update_carried()

    def _update_carried(self) -> None:
        """The dims whose error to the last reference is carried: all (``"trajectory"``) or the positions."""
        carried = torch.ones_like(self._carried)
        if self._outer_loop == "kinematic":
            carried.zero_()
            carried[list(self._position_dims or ())] = 1.0
        self._carried = carried

    @property
    def carries_state(self) -> bool:
        """True with the ``"trajectory"`` and ``"kinematic"`` loops: ``predict`` needs the last step's reference."""
        return self._outer_loop in STATEFUL_LOOPS

    def reference(self, observation: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """The generator's proposed next state ``x_r``, in raw units."""
        x = self.obs_normalizer(observation.float())
        return self.obs_normalizer.inverse(self.generator.reference(x, deterministic))

    def _step(
        self,
        observation: torch.Tensor,
        previous: tuple[torch.Tensor, ...] | None,
        starts: torch.Tensor | None,
        deterministic: bool,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        """Raw actions and ``(r_{t+1},)``, the proposed reference in raw units (the state of the stateful loops).

        Raises:
            ValueError: If ``previous`` is not one reference per observation.
        """
        x = self.obs_normalizer(observation.float())
        x_ref = self.generator.reference(x, deterministic)
        if self._outer_loop == "error":
            u = self.controller.track(x, x_ref, self._gain)
        else:
            target = x_ref
            if previous is not None:
                if len(previous) != 1 or previous[0].shape != x.shape:
                    shapes = [tuple(p.shape) for p in previous]
                    raise ValueError(
                        f"state must be the ({x.shape[0]}, {x.shape[1]}) reference this policy returned at the last "
                        f"step, got shapes {shapes}: pass back the state that predict returned for the same envs."
                    )
                r = self.obs_normalizer(previous[0])
                if starts is not None:
                    r = torch.where(starts[:, None], x, r)
                target = x_ref + torch.exp(-self._gain) * self._carried * (x - r)
            u = self.controller.track(x, target, self.controller.train_gain)
        return self.act_normalizer.inverse(u), (self.obs_normalizer.inverse(x_ref),)

    def _predict(self, observation: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        return self._step(observation, None, None, deterministic)[0]

    def forward(self, observation: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        return self._predict(observation, deterministic)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return dict(
            observation_space=self.observation_space,
            action_space=self.action_space,
            gain=self.gain,
            outer_loop=self.outer_loop,
            position_dims=self.position_dims,
        )
