"""Reusing a trained RMBIL: a copy with other settings (``with_settings``) or a new model on a trained Neural ODE
(``from_parts``), so that MBIL and RMBIL, or any two controller settings, share one dynamics fit (a mixin of the
trainer, as :mod:`sb3_rmbil.model_file` is).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from imitation.data import types
from imitation.util import logger as imit_logger

from sb3_rmbil.presets import ARCHITECTURE_FIELDS, DYNAMICS_FIELDS, INTEGRATION_FIELDS, check_fields
from sb3_rmbil.training import PhaseResult

if TYPE_CHECKING:  # pragma: no cover
    from sb3_rmbil.rmbil import RMBIL


class ReuseMixin:
    """``with_settings`` and ``from_parts`` of :class:`~sb3_rmbil.rmbil.RMBIL`."""

    def with_settings(
        self,
        *,
        rng: np.random.Generator | None = None,
        custom_logger: imit_logger.HierarchicalLogger | None = None,
        **overrides: Any,
    ) -> RMBIL:
        """A copy of this model, with every trained part, and other hyperparameters for what is trained next.

        Use it to try controller, noise or generator options on one trained Neural ODE::

            base = RMBIL(demos, sample_period=dt, robust_epochs=0)
            base.train_dynamics()
            mbil = base.with_settings(sigma_x=0.0).learn(dynamics_epochs=0)
            rmbil = base.with_settings(sigma_x=0.25).learn(dynamics_epochs=0)

        What depends on a setting follows it: a new training ``gain`` rescales the controller's input (and becomes
        the policy's gain), a new ``horizon``, ``controller_horizon`` or ``validation_fraction`` rebuilds the
        training and held-out windows. The copy keeps this model's history.

        Args:
            rng: Random generator of the copy (default: a copy of this model's, so both draw the same batches).
            custom_logger: Logger of the copy (default: a quiet one).
            **overrides: Fields of :class:`~sb3_rmbil.presets.RMBILConfig`.

        Raises:
            TypeError: For an unknown field.
            ValueError: For a field that shapes the networks (:data:`~sb3_rmbil.presets.ARCHITECTURE_FIELDS`) or
                says how the trained Neural ODE integrates (:data:`~sb3_rmbil.presets.INTEGRATION_FIELDS`), or an
                invalid value.
        """
        check_fields(overrides)
        config = dataclasses.replace(self.config, **overrides)  # validates the values
        refused = [k for k in ARCHITECTURE_FIELDS + INTEGRATION_FIELDS if getattr(config, k) != getattr(self.config, k)]
        if refused:
            raise ValueError(
                f"with_settings cannot change {refused} of a trained model: they shape its networks or how its Neural "
                "ODE integrates. Train a new RMBIL(...) with them instead."
            )
        copy_ = copy.deepcopy(self)
        copy_.config = config
        copy_.controller.train_gain = copy_.config.gain
        if copy_.config.gain != self.config.gain:
            copy_.policy.gain = copy_.config.gain
        if rng is not None:
            copy_.rng = rng
            copy_._torch_gen.manual_seed(int(rng.integers(2**31)))
        if custom_logger is not None:
            copy_._logger = custom_logger
        windows = ("horizon", "controller_horizon", "validation_fraction")
        reshaped = any(getattr(config, k) != getattr(self.config, k) for k in windows)
        if copy_._trajectories and reshaped:
            copy_._build_windows(copy_._trajectories)  # validated and flat already
        return copy_

    @classmethod
    def from_parts(cls, demonstrations: Sequence[types.Trajectory], dynamics_from: RMBIL, **kwargs: Any) -> RMBIL:
        """A new model that starts from the trained Neural ODE (and normalization) of ``dynamics_from``.

        Everything else (controller, generator, their statistics) is new, built as ``RMBIL(demonstrations,
        **kwargs)`` builds it, so MBIL and RMBIL (or any two controller settings) can share one dynamics fit. Its
        :meth:`train_dynamics` then records phase 1 as ``"reused"`` instead of training it again.

        Args:
            demonstrations: The demonstrations ``dynamics_from`` was trained on (same normalization statistics).
            dynamics_from: A model whose dynamics phase has run.
            **kwargs: Arguments of :class:`RMBIL` (``rng``, ``preset``, hyperparameters...). The spaces and the sample
                period default to those of ``dynamics_from``.

        Raises:
            ValueError: If a phase-1 setting (:data:`~sb3_rmbil.presets.DYNAMICS_FIELDS`), the sample period or the
                spaces differ from ``dynamics_from``'s, or the demonstrations' statistics do not match its.
        """
        kwargs.setdefault("observation_space", dynamics_from.goal_space or dynamics_from.observation_space)
        kwargs.setdefault("action_space", dynamics_from.action_space)
        kwargs.setdefault("sample_period", dynamics_from.sample_period)
        kwargs.setdefault("preset", dynamics_from.preset)
        model = cls(demonstrations, **kwargs)
        mine, theirs = model.config.to_dict(), dynamics_from.config.to_dict()
        differ = {k: (mine[k], theirs[k]) for k in DYNAMICS_FIELDS if mine[k] != theirs[k]}
        if differ:
            raise ValueError(
                f"from_parts: phase-1 settings differ from the donor's {differ} (new, donor). Give both the same "
                "dynamics settings, or train a new Neural ODE."
            )
        if not math.isclose(model.sample_period, dynamics_from.sample_period):
            raise ValueError(
                f"from_parts: sample period {model.sample_period} differs from the donor's {dynamics_from.sample_period}."
            )
        for name in ("observation_space", "action_space"):
            if getattr(model, name) != getattr(dynamics_from, name):
                raise ValueError(f"from_parts: the {name.replace('_', ' ')} differs from the donor's.")
        for part in ("obs_normalizer", "act_normalizer"):
            a, b = getattr(model, part).state_dict(), getattr(dynamics_from, part).state_dict()
            if any(not torch.allclose(a[k], b[k].to(a[k])) for k in a):
                raise ValueError(
                    f"from_parts: the donor was trained on other demonstrations ({part} statistics differ); its Neural "
                    "ODE works in their normalized units. Pass the demonstrations it was trained on."
                )
        model.dynamics.load_state_dict(dynamics_from.dynamics.state_dict())
        donor_phase = next((r for r in reversed(dynamics_from.history) if r.phase == "dynamics"), None)
        model._reused_dynamics = donor_phase or PhaseResult("dynamics", 0, float("nan"), "reused", 0.0, 0)
        return model
