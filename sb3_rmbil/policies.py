"""The policy used at inference (paper Fig. 1-(d)): the CVAE decoder proposes a reference, the NDI controller tracks it.

``u = pi'_phi(K_n (x_r - x_t), x_t)`` with ``x_r = decoder(z, x_t)``, ``z = 0`` when deterministic or ``z ~ N(0, I)``
otherwise. No ODE is solved in the control loop, and the gain ``K_n`` can be changed at any time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy

from sb3_rmbil.controller import NDIController
from sb3_rmbil.generator import CVAEEnsemble, CVAEGenerator
from sb3_rmbil.normalization import Normalizer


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
    """An SB3 ``BasePolicy`` whose ``predict`` refuses observations with NaN or inf (they would give NaN actions)."""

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
        return super().predict(observation, state, episode_start, deterministic)


class RMBILPolicy(FiniteObservationPolicy):
    """An SB3 policy running the RMBIL inference pipeline on raw observations.

    It works with ``imitation.data.rollout.rollout``, SB3's ``evaluate_policy`` and ``predict(obs, state,
    episode_start, deterministic)``; actions are clipped to the action space by ``predict``.

    Args:
        observation_space: A 1-D ``Box``.
        action_space: A 1-D ``Box``.
        controller: The trained (robust) NDI controller.
        generator: The trained CVAE (only its decoder is used), or a :class:`~sb3_rmbil.generator.CVAEEnsemble`
            (the mean of its members' references).
        obs_normalizer: State normalization.
        act_normalizer: Action normalization.
        gain: ``K_n`` at inference, scalar or per state dimension.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        controller: NDIController,
        generator: CVAEGenerator | CVAEEnsemble,
        obs_normalizer: Normalizer,
        act_normalizer: Normalizer,
        gain: float | Sequence[float] = 0.1,
    ) -> None:
        super().__init__(observation_space, action_space)
        self.controller = controller
        self.generator = generator
        self.obs_normalizer = obs_normalizer
        self.act_normalizer = act_normalizer
        self.register_buffer("_gain", check_gain(gain, observation_space.shape[0]))

    @property
    def gain(self) -> float | np.ndarray:
        """``K_n`` used at inference. Settable: ``policy.gain = 10.0``."""
        g = self._gain.cpu().numpy()
        return float(g) if g.ndim == 0 else g

    @gain.setter
    def gain(self, value: float | Sequence[float]) -> None:
        self._gain = check_gain(value, self.observation_space.shape[0]).to(self._gain.device)

    def reference(self, observation: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """The generator's proposed next state ``x_r``, in raw units."""
        x = self.obs_normalizer(observation.float())
        return self.obs_normalizer.inverse(self.generator.reference(x, deterministic))

    def _predict(self, observation: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        x = self.obs_normalizer(observation.float())
        x_ref = self.generator.reference(x, deterministic)
        return self.act_normalizer.inverse(self.controller.track(x, x_ref, self._gain))

    def forward(self, observation: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        return self._predict(observation, deterministic)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return dict(observation_space=self.observation_space, action_space=self.action_space, gain=self.gain)
