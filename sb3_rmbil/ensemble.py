"""Several independent RMBIL fits that act with their mean action (beyond the paper: the reliability of a fit).

Why: one RMBIL fit can fail on its training seed with nothing in its losses to show it (``docs/results.md``, "Why
an RMBIL seed fails"). Averaging fits removes a failing member only when most members are good: with 50 Hopper
demonstrations and the default preset, one of the 8 harness fits rated alone scored 0.74 and the three 3-member
ensembles 0.990 / 0.992 / 0.984 (``benchmarks/results/hopper_fast_noval``); with a preset that fails more often
(the held-out tail of ``validation_fraction=0.1``), 5 of 9 fits were below 0.9 and the ensembles reached 0.98 /
0.92 / 0.36 (``benchmarks/results/hopper_ensemble``). The benchmark harness fits RMBIL as an ensemble of 3.

Each member is a whole :class:`~sb3_rmbil.rmbil.RMBIL` (its own Neural ODE, controller and generator) trained on the
same demonstrations with its own seed. At inference each member's action is clipped to the action space, as its
controller was trained (closed-loop rollouts clamp the actions), and the ensemble acts with their mean. ``K_n`` is
set on every member at once, so the gain stays a knob of the whole policy.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from imitation.data import types
from imitation.util import logger as imit_logger
from stable_baselines3.common.utils import get_device
from torch import nn

from sb3_rmbil.controller import clamp_actions
from sb3_rmbil.policies import FiniteObservationPolicy, RMBILPolicy
from sb3_rmbil.presets import CONFIG_FIELDS, RMBILConfig, make_config, resolve_sample_period
from sb3_rmbil.rmbil import RMBIL
from sb3_rmbil.save_util import load_archive, save_archive
from sb3_rmbil.training import PhaseResult, quiet_logger

_FORMAT = "sb3_rmbil.RMBILEnsemble"


class RMBILEnsemblePolicy(FiniteObservationPolicy):
    """The mean of the clipped actions of several :class:`~sb3_rmbil.policies.RMBILPolicy` (an SB3 policy).

    Args:
        members: Policies of the same spaces.

    Raises:
        ValueError: For no members, or members of different spaces.
    """

    def __init__(self, members: Sequence[RMBILPolicy]) -> None:
        if not members:
            raise ValueError("An RMBIL ensemble needs at least one member.")
        first = members[0]
        if any(m.observation_space != first.observation_space or m.action_space != first.action_space for m in members):
            raise ValueError("The members of an RMBIL ensemble must share their observation and action spaces.")
        super().__init__(first.observation_space, first.action_space)
        self.members = nn.ModuleList(members)
        low, high = first.action_space.low, first.action_space.high
        self._clip = bool(np.all(np.isfinite(low)) and np.all(np.isfinite(high)))
        self.register_buffer("_low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("_high", torch.as_tensor(high, dtype=torch.float32))

    @property
    def gain(self) -> float | np.ndarray:
        """``K_n`` of every member at inference. Settable: ``policy.gain = 1.0`` sets all of them."""
        return self.members[0].gain

    @gain.setter
    def gain(self, value: float | Sequence[float]) -> None:
        for member in self.members:
            member.gain = value

    @property
    def outer_loop(self) -> str:
        """The members' outer loop (:data:`sb3_rmbil.policies.OUTER_LOOPS`). Settable: it sets all of them."""
        return self.members[0].outer_loop

    @outer_loop.setter
    def outer_loop(self, value: str) -> None:
        for member in self.members:
            member.outer_loop = value

    @property
    def position_dims(self) -> tuple[int, ...] | None:
        """The members' position dims (the ``"kinematic"`` loop's). Settable: it sets all of them."""
        return self.members[0].position_dims

    @position_dims.setter
    def position_dims(self, value: Sequence[int] | None) -> None:
        for member in self.members:
            member.position_dims = value

    @property
    def carries_state(self) -> bool:
        """True with a stateful outer loop (``"trajectory"``, ``"kinematic"``); the state holds one reference per
        member."""
        return self.members[0].carries_state

    def _step(
        self,
        observation: torch.Tensor,
        previous: tuple[torch.Tensor, ...] | None,
        starts: torch.Tensor | None,
        deterministic: bool,
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        """The mean clipped action, and each member's state (one reference per member, in member order).

        Raises:
            ValueError: If ``previous`` does not hold one reference per member.
        """
        if previous is not None and len(previous) != len(self.members):
            raise ValueError(
                f"state must hold one reference per member ({len(self.members)}), got {len(previous)}: pass back "
                "the state that predict returned."
            )
        steps = [
            m._step(observation, None if previous is None else previous[i : i + 1], starts, deterministic)
            for i, m in enumerate(self.members)
        ]
        return self._mean(torch.stack([a for a, _ in steps])), tuple(r for _, state in steps for r in state)

    def _mean(self, actions: torch.Tensor) -> torch.Tensor:
        if self._clip:
            actions = clamp_actions(actions, (self._low, self._high))
        return actions.mean(dim=0)

    def _predict(self, observation: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        return self._mean(torch.stack([m._predict(observation, deterministic) for m in self.members]))

    def forward(self, observation: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        return self._predict(observation, deterministic)


class RMBILEnsemble:
    """``n_members`` RMBIL fits on the same demonstrations with different seeds, acting with their mean action.

    Example:
        >>> from sb3_rmbil import RMBILEnsemble, demos
        >>> ensemble = RMBILEnsemble(demos.load("Hopper-v4", n_episodes=10), n_members=3, sample_period=0.008).learn()
        >>> action, _ = ensemble.policy.predict(obs, deterministic=True)

    Args:
        demonstrations: Expert trajectories, as for :class:`~sb3_rmbil.rmbil.RMBIL`.
        n_members: Number of fits.
        seeds: Seed of each member's random generator (``np.random.default_rng(seed)``); drawn from ``rng`` when
            None. A member with seed ``s`` is the fit ``RMBIL(demonstrations, rng=np.random.default_rng(s), ...)``.
        rng: Random generator that draws the seeds when ``seeds`` is None; a fresh one when None.
        custom_logger: An imitation ``HierarchicalLogger`` shared by the members; they train one after the other,
            so its records are member 0's epochs, then member 1's, under the same keys.
        **rmbil_kwargs: Every other argument of :class:`~sb3_rmbil.rmbil.RMBIL` (spaces, ``preset``,
            ``sample_period``, ``device``, hyperparameters), the same for all members.

    Raises:
        ValueError: For ``n_members < 1``, or ``seeds`` of another length than ``n_members`` or with repeats.
        TypeError: For a non-integer ``n_members`` or seed, and what :class:`~sb3_rmbil.rmbil.RMBIL` raises.
    """

    def __init__(
        self,
        demonstrations: Sequence[types.Trajectory] | None = None,
        *,
        n_members: int = 3,
        seeds: Sequence[int] | None = None,
        rng: np.random.Generator | None = None,
        custom_logger: imit_logger.HierarchicalLogger | None = None,
        **rmbil_kwargs: Any,
    ) -> None:
        if not isinstance(n_members, (int, np.integer)) or isinstance(n_members, bool):
            raise TypeError(f"n_members must be an integer, got {n_members!r}.")
        if n_members < 1:
            raise ValueError(f"n_members must be >= 1, got {n_members}.")
        if seeds is None:
            if rng is not None and not isinstance(rng, np.random.Generator):
                raise TypeError(
                    f"rng must be a numpy.random.Generator, e.g. np.random.default_rng(0), got {type(rng).__name__}."
                )
            seeds = (rng or np.random.default_rng()).integers(2**31, size=int(n_members)).tolist()
        self.seeds = _checked_seeds(seeds, int(n_members))
        if rmbil_kwargs.get("sample_period") is None:  # warn once, at the caller's line, not once per member
            hyperparameters = {k: v for k, v in rmbil_kwargs.items() if k in CONFIG_FIELDS}
            config = make_config(rmbil_kwargs.get("preset", "default"), **hyperparameters)
            rmbil_kwargs["sample_period"] = resolve_sample_period(None, config.time_unit)
        self.logger = custom_logger or quiet_logger()
        self._demonstrations = None if demonstrations is None else list(demonstrations)
        self.members: list[RMBIL] = []
        # The global torch state right after each member is built, restored before it trains: the CVAE draws its
        # reparameterization noise from it, so a member then trains exactly as RMBIL(..., rng=default_rng(seed)).
        self._torch_states: list[torch.Tensor] | None = []
        for s in self.seeds:
            self.members.append(RMBIL(demonstrations, rng=np.random.default_rng(s), custom_logger=self.logger, **rmbil_kwargs))
            self._torch_states.append(torch.get_rng_state())
        self._policy: RMBILEnsemblePolicy | None = None
        #: Members that the last :meth:`learn` loaded from its ``checkpoint_dir`` instead of training them.
        self.resumed: list[int] = []

    @classmethod
    def from_members(cls, members: Sequence[RMBIL], seeds: Sequence[int] | None = None) -> RMBILEnsemble:
        """An ensemble of existing (fitted or loaded) models.

        Args:
            members: Models of the same spaces.
            seeds: Their seeds, as recorded (None when unknown: ``-1`` each).

        Raises:
            ValueError: For no members, members of different spaces or sample periods, or a ``seeds`` length that
                differs from the members'.
        """
        members = list(members)
        if not members:
            raise ValueError("An RMBIL ensemble needs at least one member.")
        if any(not math.isclose(m.sample_period, members[0].sample_period) for m in members):
            raise ValueError("The members of an RMBIL ensemble must share their sample period.")
        ensemble = cls.__new__(cls)
        ensemble.seeds = [-1] * len(members) if seeds is None else [int(s) for s in seeds]
        if len(ensemble.seeds) != len(members):
            raise ValueError(f"{len(ensemble.seeds)} seeds for {len(members)} members.")
        ensemble.logger = members[0].logger
        ensemble._demonstrations = None
        ensemble._torch_states = None
        ensemble.resumed = []
        ensemble.members = members
        ensemble._policy = None
        return ensemble

    @classmethod
    def from_parts(
        cls, demonstrations: Sequence[types.Trajectory], dynamics_from: RMBILEnsemble, **rmbil_kwargs: Any
    ) -> RMBILEnsemble:
        """Member ``m`` starts from the Neural ODE of ``dynamics_from``'s member ``m``, with its seed
        (:meth:`sb3_rmbil.rmbil.RMBIL.from_parts`, which checks that the phase-1 settings agree): an MBIL ensemble
        that shares an RMBIL ensemble's models."""
        members, states = [], []
        for donor, s in zip(dynamics_from.members, dynamics_from.seeds, strict=True):
            members.append(RMBIL.from_parts(demonstrations, dynamics_from=donor, rng=np.random.default_rng(s), **rmbil_kwargs))
            states.append(torch.get_rng_state())  # as in __init__: each member then trains as it would alone
        ensemble = cls.from_members(members, dynamics_from.seeds)
        ensemble._demonstrations, ensemble._torch_states = list(demonstrations), states
        return ensemble

    # ------------------------------------------------------------------ training
    def learn(
        self, progress_bar: bool = True, checkpoint_dir: str | os.PathLike | None = None, **epochs: int | None
    ) -> RMBILEnsemble:
        """Fits every member (:meth:`sb3_rmbil.rmbil.RMBIL.learn`), one after the other, and returns self.

        Args:
            progress_bar: Show the members' progress bars.
            checkpoint_dir: When given, each finished member is saved there as ``member<m>_seed<s>.zip`` at once,
                and a member whose file is already there (with the same configuration) is loaded instead of
                trained: an interrupted fit resumes without losing the members it finished.
            **epochs: Epoch caps, as for :meth:`sb3_rmbil.rmbil.RMBIL.learn`.
        """
        folder = None if checkpoint_dir is None else Path(checkpoint_dir)
        self.resumed = []
        for m, (member, seed) in enumerate(zip(self.members, self.seeds, strict=True)):
            path = None if folder is None else folder / f"member{m}_seed{seed}.zip"
            if path is not None and path.exists():
                self.members[m] = self._resume(member, path)
                self.resumed.append(m)
                continue
            if self._torch_states is not None:
                torch.set_rng_state(self._torch_states[m])
            member.learn(progress_bar=progress_bar, **epochs)
            if path is not None:
                member.save(path)
        self._policy = None
        return self

    def _resume(self, member: RMBIL, path: Path) -> RMBIL:
        loaded = RMBIL.load(path, device=member.device, demonstrations=self._demonstrations, custom_logger=self.logger)
        if loaded.config != member.config or not math.isclose(loaded.sample_period, member.sample_period):
            raise ValueError(
                f"{path} holds a member of another configuration or sample period; remove it, or give the "
                "ensemble another checkpoint_dir."
            )
        return loaded

    # ------------------------------------------------------------------ the fit
    @property
    def policy(self) -> RMBILEnsemblePolicy:
        """The inference policy: the members' clipped actions, averaged (an SB3 ``BasePolicy``)."""
        if self._policy is None:
            self._policy = RMBILEnsemblePolicy([m.policy for m in self.members])
        return self._policy

    @property
    def config(self) -> RMBILConfig:
        """The members' configuration (they share it)."""
        return self.members[0].config

    @property
    def sample_period(self) -> float:
        """The members' sample period."""
        return self.members[0].sample_period

    @property
    def history(self) -> list[list[PhaseResult]]:
        """Each member's :attr:`sb3_rmbil.rmbil.RMBIL.history`."""
        return [m.history for m in self.members]

    # ------------------------------------------------------------------ save / load
    def save(self, path: str | os.PathLike, overwrite: bool = False) -> str:
        """Saves every member in one file (as :meth:`sb3_rmbil.rmbil.RMBIL.save` saves one).

        Raises:
            FileExistsError: If the file exists and ``overwrite`` is False.
        """
        parts = [m.archive_parts() for m in self.members]
        meta = {"seeds": self.seeds, "members": [p[0] for p in parts]}
        state = {f"member{m}": p[1] for m, p in enumerate(parts)}
        return str(save_archive(path, _FORMAT, meta, state, overwrite))

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        device: str | torch.device = "auto",
        demonstrations: Sequence[types.Trajectory] | None = None,
    ) -> RMBILEnsemble:
        """Loads an ensemble written by :meth:`save` (nothing is unpickled).

        Each member's random generator is ``np.random.default_rng(seed)`` with its recorded seed, as when the ensemble
        was made, so training a loaded member further is reproducible (a member of unknown seed, ``-1``, gets a fresh
        one).

        Raises:
            ValueError: If the file is not an RMBIL ensemble, or its weights do not match its description.
        """
        device = get_device(device)
        meta, state = load_archive(path, _FORMAT, device)
        members = [
            RMBIL.from_archive_parts(
                member_meta,
                state[f"member{m}"],
                device,
                demonstrations,
                rng=np.random.default_rng(seed) if seed >= 0 else None,
                source=f"{path} member {m}",
            )
            for m, (member_meta, seed) in enumerate(zip(meta["members"], meta["seeds"], strict=True))
        ]
        return cls.from_members(members, meta["seeds"])


def _checked_seeds(seeds: Sequence[int], n_members: int) -> list[int]:
    out = []
    for s in seeds:
        if not isinstance(s, (int, np.integer)) or isinstance(s, bool) or s < 0:
            raise TypeError(f"seeds must be non-negative integers, got {s!r}.")
        out.append(int(s))
    if len(out) != n_members:
        raise ValueError(f"{len(out)} seeds for n_members={n_members}; give one seed per member.")
    if len(set(out)) != len(out):
        raise ValueError(f"seeds repeat ({out}): members with one seed would be the same fit.")
    return out
