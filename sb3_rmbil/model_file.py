"""The RMBIL model file: what :meth:`RMBIL.save` writes and :meth:`RMBIL.load` reads (a mixin of the trainer).

A model file is a pickle-free archive (:mod:`sb3_rmbil.save_util`) holding the hyperparameters, the spaces, the sample
period, the inference gain and outer loop and the training phases' results (``history``) as JSON, and the normalizers
and the three networks as tensors.
``archive_parts`` and ``from_archive_parts`` give the same two halves to containers that store several models in one
file (:class:`sb3_rmbil.ensemble.RMBILEnsemble`). Files of older versions are converted on load.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from imitation.data import types
from imitation.util import logger as imit_logger
from stable_baselines3.common.utils import get_device

from sb3_rmbil import goals
from sb3_rmbil.presets import CONFIG_FIELDS, PRESETS
from sb3_rmbil.save_util import box_from_json, box_to_json, load_archive, save_archive
from sb3_rmbil.training import PhaseResult

if TYPE_CHECKING:  # pragma: no cover
    from sb3_rmbil.rmbil import RMBIL

#: Format marker of an RMBIL model file.
FORMAT = "sb3_rmbil.RMBIL"
#: The trained parts of a model, as saved.
PARTS = ("obs_normalizer", "act_normalizer", "dynamics", "controller", "generator")
#: Hyperparameters added since the first model files were written (sb3_rmbil 0.1.0 began with Table 3's fields and
#: ``action_consistency``), each with the value that reproduces what a file written before it did. Loading fills an
#: absent field with this value, not with the preset's present one, so the loaded configuration says how the model
#: was trained: a default file from before the CVAE's closed-loop refinement keeps it off, one from before
#: ``tol_unit`` keeps absolute tolerances. The harness reads run folders with the same map
#: (``benchmarks.methods.rmbil``). A new field belongs here, with its "off" value, in the commit that adds it.
ADDED_FIELDS: dict[str, Any] = {
    "generator_kind": "cvae",
    "generator_noise": 0.0,
    "dynamics_weight_decay": 0.0,
    "generator_weight_decay": 0.0,
    "generator_action_consistency": 0.0,
    "generator_closed_loop_epochs": 0,
    "generator_closed_loop_sigma": 0.2,
    "generator_closed_loop_lr": 1e-4,
    "generator_members": 1,
    "dynamics_members": 1,
    "horizon_curriculum": 0,
    "controller_horizon": None,
    "validation_fraction": 0.0,
    "patience": 0,
    "min_improvement": 1e-3,
    "tol_unit": "absolute",
    "time_unit": "period",
}
#: Hyperparameters renamed since, old name to new: an epoch of at most ``max_windows_per_epoch`` windows became one of
#: exactly ``windows_per_epoch`` windows (the same when the data has more windows than that, and for None).
RENAMED_FIELDS: dict[str, str] = {"max_windows_per_epoch": "windows_per_epoch"}


def upgrade_config(config: Mapping[str, Any], source: str = "the model file") -> dict[str, Any]:
    """A file's hyperparameters under the present fields: renamed fields under their new names, fields newer than
    the file at their :data:`ADDED_FIELDS` value.

    Raises:
        ValueError: If the file holds a field that this version of sb3_rmbil does not know (``source`` names it).
    """
    out = {RENAMED_FIELDS.get(k, k): v for k, v in config.items()}
    unknown = sorted(set(out) - CONFIG_FIELDS)
    if unknown:
        raise ValueError(
            f"{source} holds hyperparameters that this version of sb3_rmbil does not know ({unknown}): it was "
            "written by a newer version. Load it with that version, or upgrade sb3_rmbil."
        )
    return {**ADDED_FIELDS, **out}


class ModelFileMixin:
    """``save``, ``load``, ``archive_parts`` and ``from_archive_parts`` of :class:`~sb3_rmbil.rmbil.RMBIL`."""

    def save(self, path: str | os.PathLike, overwrite: bool = False) -> str:
        """Saves everything needed to act and to keep training: hyperparameters, spaces, all weights.

        Args:
            path: Destination (``.zip`` is appended when it has no suffix).
            overwrite: Replace an existing file; by default an existing file raises ``FileExistsError``.

        Returns:
            The path written.
        """
        meta, state = self.archive_parts()
        return str(save_archive(path, FORMAT, meta, state, overwrite))

    def archive_parts(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """``(meta, state)``: the JSON description and the state dicts that :meth:`save` writes (and
        :meth:`from_archive_parts` reads), for containers that store several models in one file."""
        meta = {
            "preset": self.preset,
            "config": self.config.to_dict(),
            "sample_period": self.sample_period,
            "observation_space": box_to_json(self.observation_space),
            "action_space": box_to_json(self.action_space),
            "gain": np.asarray(self.policy.gain).tolist(),
            "outer_loop": self.policy.outer_loop,
            "position_dims": None if self.policy.position_dims is None else list(self.policy.position_dims),
            **({"goal_space": goals.space_to_json(self.goal_space)} if self.goal_space is not None else {}),
            "fitted_statistics": self._fitted_statistics,
            "history": [dataclasses.asdict(r) for r in self.history],
        }
        return meta, {name: getattr(self, name).state_dict() for name in PARTS}

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        device: str | torch.device = "auto",
        demonstrations: Sequence[types.Trajectory] | None = None,
        custom_logger: imit_logger.HierarchicalLogger | None = None,
        rng: np.random.Generator | None = None,
    ) -> RMBIL:
        """Loads a model written by :meth:`save` without unpickling anything.

        Args:
            path: The model file.
            device: Torch device for the networks.
            demonstrations: Optional data to continue training on.
            custom_logger: Logger of the loaded trainer.
            rng: Random generator of the loaded trainer.

        Raises:
            ValueError: If the file is not an RMBIL model.
        """
        device = get_device(device)
        meta, state = load_archive(path, FORMAT, device)
        return cls.from_archive_parts(meta, state, device, demonstrations, custom_logger, rng, source=str(path))

    @classmethod
    def from_archive_parts(
        cls,
        meta: dict[str, Any],
        state: dict[str, Any],
        device: str | torch.device = "auto",
        demonstrations: Sequence[types.Trajectory] | None = None,
        custom_logger: imit_logger.HierarchicalLogger | None = None,
        rng: np.random.Generator | None = None,
        source: str = "the model file",
    ) -> RMBIL:
        """The model described by :meth:`archive_parts`' ``(meta, state)``; see :meth:`load` for the arguments.

        Raises:
            ValueError: If the weights do not match the hyperparameters, or the file holds a hyperparameter that this
                version does not know (``source`` names the file in the message).
        """
        # Every field is now set, from the file or at what a file without it did; the preset's name is only recorded.
        # A preset renamed or removed since (``"fast"`` became the default in issue #14) takes the default's place.
        config = upgrade_config(meta["config"], source)
        preset = meta["preset"] if meta["preset"] in PRESETS else "default"
        goal_space = meta.get("goal_space")
        model = cls(
            observation_space=goals.space_from_json(goal_space) if goal_space else box_from_json(meta["observation_space"]),
            action_space=box_from_json(meta["action_space"]),
            device=get_device(device),
            custom_logger=custom_logger,
            rng=rng,
            preset=preset,
            sample_period=meta["sample_period"],
            **{k: tuple(v) if isinstance(v, list) else v for k, v in config.items()},
        )
        controller = dict(state.get("controller", {}))
        if "nu_scale" in controller:  # files of sb3_rmbil <= 0.1 stored train_gain * step_scale in one buffer
            controller["step_scale"] = controller.pop("nu_scale") / model.config.gain
            state = {**state, "controller": controller}
        dynamics = state.get("dynamics", {})
        if "output_scale" not in dynamics and model.config.time_unit == "period":  # files from before time_unit
            state = {**state, "dynamics": {**dynamics, "output_scale": model.dynamics.output_scale.clone()}}
        for name in PARTS:
            try:
                getattr(model, name).load_state_dict(state[name])
            except (KeyError, RuntimeError) as err:
                raise ValueError(
                    f"{source}: the weights of {name!r} do not match the hyperparameters in its JSON ({err}). "
                    "The file was edited or is damaged: save the model again."
                ) from None
        model.policy.gain = meta["gain"]
        model.policy.position_dims = meta.get("position_dims")  # before the loop that may need them
        model.policy.outer_loop = meta.get("outer_loop", "error")  # files from before the outer loop: Eq. (5)
        model._fitted_statistics = bool(meta.get("fitted_statistics", True))
        # What the phases did and cost (files from before it: none recorded).
        model.history = [PhaseResult(**r) for r in meta.get("history", [])]
        if demonstrations is not None:
            model.set_demonstrations(demonstrations)
        return model
