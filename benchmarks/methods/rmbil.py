"""RMBIL and MBIL in the harness: one fit evaluated at several gains, and MBIL that starts from RMBIL's Neural ODE."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from stable_baselines3.common.policies import BasePolicy

from benchmarks.methods.base import Learner
from benchmarks.methods.evaluation import env_spaces
from benchmarks.seeds import MEMBER_SEED_STRIDE
from sb3_rmbil import RMBIL, RMBILEnsemble, goals
from sb3_rmbil.dataset import action_excitation
from sb3_rmbil.envs import position_dims
from sb3_rmbil.model_file import ADDED_FIELDS
from sb3_rmbil.policies import OUTER_LOOPS
from sb3_rmbil.presets import make_config

#: Settings (``n_members``, ``eval_outer_loops``) added after run folders existed, and configuration fields added
#: after model files existed (:data:`sb3_rmbil.model_file.ADDED_FIELDS`), with the value that means what the folders
#: and files written before them hold.
_LEGACY: dict[str, Any] = {"n_members": 1, "eval_outer_loops": ["error"], **ADDED_FIELDS}


def _variant_label(name: str, gain: float, loop: str, n_gains: int) -> str:
    """``rmbil`` alone for one gain of the ``"error"`` loop; else ``rmbil[K=1]``, ``rmbil[K=1,trajectory]``..."""
    parts = ([f"K={gain:g}"] if n_gains > 1 else []) + ([loop] if loop != "error" else [])
    return f"{name}[{','.join(parts)}]" if parts else name


class RMBILLearner(Learner):
    """RMBIL (``sb3_rmbil.RMBIL``), evaluated at several feedback gains ``K_n`` from one fit.

    Settings:
        preset: RMBIL preset name (``sb3_rmbil.presets.PRESETS``).
        overrides: Hyperparameter overrides (fields of ``sb3_rmbil.presets.RMBILConfig``).
        eval_gains: ``K_n`` values set at inference (``model.policy.gain = k``); one variant each, named
            ``rmbil[K=k]``. With a single gain the variant is just ``rmbil``.
        eval_outer_loops: Outer loops set at inference (``model.policy.outer_loop``,
            :data:`sb3_rmbil.policies.OUTER_LOOPS`); each gain is evaluated with each, and a loop other than
            ``"error"`` is named in the variant (``rmbil[K=1,trajectory]``). ``"kinematic"`` takes the env's position
            dims from ``sb3_rmbil.envs.position_dims``.
        device: Torch device.
        n_members: Fits per cell (``sb3_rmbil.RMBILEnsemble``, acting with their mean clipped action); member ``m``
            has seed ``seed + m * MEMBER_SEED_STRIDE``. 1 (the default) is one plain RMBIL fit.
    """

    name = "rmbil"
    defaults: ClassVar[dict[str, Any]] = dict(
        preset="default",
        overrides={},
        eval_gains=[0.1, 1.0, 10.0],
        eval_outer_loops=["error"],
        device="cpu",
        n_members=1,
    )
    legacy: ClassVar[dict[str, Any]] = _LEGACY  # settings and configuration fields alike

    def fingerprint(self) -> dict[str, Any]:
        """The settings plus the configuration they resolve to, so that a resumed run notices a preset whose
        content changed under the same name. Settings and fields added since run folders were first written are
        left out at the value that means what those folders hold (:data:`_LEGACY`), so the folders still resume."""
        config = make_config(self.settings["preset"], **self._overrides()).to_dict()
        return self.comparable(dict(self.settings, config=config))

    def comparable(self, record: dict[str, Any]) -> dict[str, Any]:
        """``record`` without the settings and configuration fields that hold their :data:`_LEGACY` value: a folder
        written before a field existed and one written with it at that value compare equal."""
        out = super().comparable({k: v for k, v in record.items() if k != "config"})
        if "config" in record:
            out["config"] = super().comparable(record["config"])
        return out

    @property
    def _n_members(self) -> int:
        n = self.settings["n_members"]
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ValueError(f"{self.name}: n_members must be an integer >= 1, got {n!r}.")
        return n

    def _member_seeds(self, seed: int) -> list[int]:
        return [seed + m * MEMBER_SEED_STRIDE for m in range(self._n_members)]

    def _overrides(self) -> dict[str, Any]:
        return {k: tuple(v) if isinstance(v, list) else v for k, v in self.settings["overrides"].items()}

    def _model_kwargs(self, env_id: str, seed: int, logger: Any) -> dict[str, Any]:
        """Keyword arguments of ``RMBIL(...)`` for this method on ``env_id`` (spaces and sample period of the env)."""
        obs_space, act_space, dt = env_spaces(env_id)
        return dict(
            observation_space=obs_space,
            action_space=act_space,
            rng=np.random.default_rng(seed),
            device=self.settings["device"],
            custom_logger=logger,
            preset=self.settings["preset"],
            sample_period=dt,
            **self._overrides(),
        )

    def _make_model(self, demos, env_id, seed, logger) -> RMBIL | RMBILEnsemble:
        kwargs = self._model_kwargs(env_id, seed, logger)
        if self._n_members == 1:
            return RMBIL(demos, **kwargs)
        del kwargs["rng"]
        return RMBILEnsemble(demos, n_members=self._n_members, seeds=self._member_seeds(seed), **kwargs)

    def _fit_info(self) -> dict[str, Any]:
        """Sample period, configuration and phases (with ``member`` and ``member_seeds`` for an ensemble; a member
        resumed from :attr:`work_dir` lists the phases it ran when it was trained, and their ``resumed_seconds``)."""
        info: dict[str, Any] = dict(sample_period=self.model.sample_period, rmbil_config=self.model.config.to_dict())
        if isinstance(self.model, RMBILEnsemble):
            info["member_seeds"] = self.model.seeds
            info["resumed_members"] = self.model.resumed  # loaded from work_dir
            info["phases"] = [dict(dataclasses.asdict(r), member=m) for m, h in enumerate(self.model.history) for r in h]
            if self.model.resumed:
                resumed = [p["seconds"] for p in info["phases"] if p["member"] in self.model.resumed]
                info["resumed_seconds"] = float(sum(resumed))
        else:
            info["phases"] = [dataclasses.asdict(r) for r in self.model.history]
        return info

    def _fit(self, demos, env_id, seed, *, logger, progress_bar) -> dict[str, Any]:
        self.model = self._make_model(demos, env_id, seed, logger)
        self._learn(progress_bar)
        self._use_policy(env_id)
        flat, _ = goals.flatten_demonstrations(demos, None, flat_model=False)  # a goal task's DictObs as RMBIL's state
        return dict(self._fit_info(), action_excitation=action_excitation(flat))

    def _learn(self, progress_bar: bool) -> None:
        """``model.learn()``; an ensemble keeps each finished member in :attr:`work_dir`, and resumes from it."""
        if isinstance(self.model, RMBILEnsemble):
            self.model.learn(progress_bar=progress_bar, checkpoint_dir=self.work_dir)
        else:
            self.model.learn(progress_bar=progress_bar)

    def _gains(self) -> list[float]:
        gains = self.settings["eval_gains"]
        return [float(self.model.config.gain)] if gains is None else [float(g) for g in gains]

    def variants(self, purpose: str = "demos") -> Iterator[tuple[str, BasePolicy]]:
        """One variant per gain of ``eval_gains`` and outer loop of ``eval_outer_loops``; the policy's gain and loop
        are restored afterwards."""
        del purpose
        gains = self._gains()
        loops = OUTER_LOOPS.check_all(self.settings["eval_outer_loops"])
        policy = self.model.policy
        saved = policy.gain, policy.outer_loop
        try:
            for loop in loops:
                policy.outer_loop = loop
                for gain in gains:
                    policy.gain = gain
                    yield _variant_label(self.name, gain, loop, len(gains)), policy
        finally:
            policy.gain, policy.outer_loop = saved

    def save(self, directory: str | Path) -> None:
        """Writes ``rmbil.zip`` (``RMBIL.save`` or ``RMBILEnsemble.save``: hyperparameters, spaces and all weights,
        the dynamics included)."""
        self.model.save(Path(directory) / "rmbil.zip")

    def _load(self, directory: Path, env_id: str) -> None:
        cls = RMBIL if self._n_members == 1 else RMBILEnsemble
        self.model = cls.load(directory / "rmbil.zip", device=self.settings["device"])
        self._use_policy(env_id)

    def _use_policy(self, env_id: str) -> None:
        """Takes the model's policy, with the env's position dims where they are known (the ``"kinematic"`` loop's;
        a fit stored before the loop existed has none)."""
        self._policy = self.model.policy
        if self._policy.position_dims is not None:
            return
        try:
            dims = position_dims(env_id)
        except ValueError:  # a layout not listed: the "kinematic" loop, if asked for, says what to set
            return
        self._policy.position_dims = dims


class MBILLearner(RMBILLearner):
    """MBIL: RMBIL without noise injection, ``RMBIL(..., sigma_x=0)`` (phase 3 is skipped).

    Settings are RMBIL's, plus:

    * ``equalize_epochs``: when True (the default), the controller phase gets the robust phase's epochs too
      (``controller_epochs += robust_epochs``), so MBIL and RMBIL train the controller for the same number of epochs
      and the comparison isolates the noise. On Hopper this matters: with 15 fewer epochs MBIL reached 0.82
      normalized, with the same epochs 0.97 (``benchmarks/results/ablation_hopper``, variants ``ac`` and ``ac+40ep``).
      False gives the plain ``sigma_x=0`` ablation.
    * ``reuse_dynamics``: when True (the default), the harness first fits (or loads) the ``rmbil`` cell with the same
      env, demonstrations and seed, and MBIL starts from its Neural ODE instead of training its own (phase 1 is
      ``reused`` in MBIL's phases; ``dynamics_from`` in the info names the fit it came from). Trained alone, the
      model would be the same one: same data, same seed, same phase-1 settings (``RMBIL.from_parts`` checks them).
      The pair then differs only in the controller's training, which is what the comparison is about, and MBIL costs
      half as much. Its ``fit_seconds`` still counts the reused phase (``own_fit_seconds`` without it). Without a
      companion (``Learner.fit`` called directly) MBIL trains its own dynamics.

    ``eval_gains`` defaults to the training gain only.
    """

    name = "mbil"
    defaults: ClassVar[dict[str, Any]] = dict(
        preset="default",
        overrides={},
        eval_gains=None,
        eval_outer_loops=["error"],
        device="cpu",
        n_members=1,
        equalize_epochs=True,
        reuse_dynamics=True,
    )

    def __init__(self, **settings: Any) -> None:
        super().__init__(**settings)
        self._donor: tuple[RMBIL, dict[str, Any], str] | None = None

    def _overrides(self) -> dict[str, Any]:
        overrides = {**super()._overrides(), "sigma_x": 0.0}
        if self.settings["equalize_epochs"]:
            cfg = make_config(self.settings["preset"], **{k: v for k, v in overrides.items() if k != "sigma_x"})
            overrides["controller_epochs"] = cfg.controller_epochs + cfg.robust_epochs
        return overrides

    def companion(self) -> str | None:
        """``"rmbil"`` with ``reuse_dynamics``: MBIL starts from that cell's Neural ODE."""
        return "rmbil" if self.settings["reuse_dynamics"] else None

    def use_companion(self, learner: Learner, info: dict[str, Any], directory: str | Path) -> None:
        """Takes the Neural ODE of a finished RMBIL fit of the same cell (checked by :meth:`sb3_rmbil.RMBIL.from_parts`).

        Raises:
            TypeError: If ``learner`` is not a fitted RMBIL learner.
        """
        if not isinstance(learner, RMBILLearner) or not hasattr(learner, "model"):
            raise TypeError(f"mbil reuses the dynamics of a fitted rmbil learner, got {type(learner).__name__}.")
        self._donor = (learner.model, info, str(directory))

    def _fit(self, demos, env_id, seed, *, logger, progress_bar) -> dict[str, Any]:
        if self._donor is None:
            return {**super()._fit(demos, env_id, seed, logger=logger, progress_bar=progress_bar), "dynamics_from": None}
        donor, donor_info, directory = self._donor
        kwargs = self._model_kwargs(env_id, seed, logger)
        try:
            if isinstance(donor, RMBILEnsemble) != (self._n_members > 1) or (
                isinstance(donor, RMBILEnsemble) and donor.seeds != self._member_seeds(seed)
            ):
                raise ValueError(
                    f"it has other members ({getattr(donor, 'seeds', [seed])} against {self._member_seeds(seed)})."
                )
            if isinstance(donor, RMBILEnsemble):
                del kwargs["rng"]
                self.model = RMBILEnsemble.from_parts(demos, dynamics_from=donor, **kwargs)
            else:
                self.model = RMBIL.from_parts(demos, dynamics_from=donor, **kwargs)
        except ValueError as err:
            raise ValueError(
                f"mbil cannot reuse the Neural ODE of the rmbil fit in {directory}: {err} Give both methods the same "
                "RMBIL configuration and cell, or set reuse_dynamics=False for mbil."
            ) from None
        self._learn(progress_bar)  # phase 1 is recorded as "reused"
        self._use_policy(env_id)
        donor_phases = [p for p in donor_info["phases"] if p["phase"] == "dynamics"]  # one per member
        return dict(
            self._fit_info(),
            dynamics_from=dict(fit=directory, phase=donor_phases[0] if len(donor_phases) == 1 else donor_phases),
            reused_seconds=float(sum(p["seconds"] for p in donor_phases)),
        )
