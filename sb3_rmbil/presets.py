"""Hyperparameters of RMBIL as data: :class:`RMBILConfig` and the named presets of :data:`PRESETS`.

``"paper"`` is Table 3 of the appendix; ``"default"`` is sized for a 2-core CPU by measurement (see the README for
how and why it differs); ``"rk4"`` is the default before issue #14, at about twice the cost; ``"tiny"`` is for tests
and smoke runs. Any field can be overridden by keyword in :class:`~sb3_rmbil.rmbil.RMBIL`.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_rmbil.dynamics import DYNAMICS_STRUCTURES, SOLVERS
from sb3_rmbil.generator import GENERATORS
from sb3_rmbil.networks import ACTIVATIONS
from sb3_rmbil.noise_injection import NOISE_MODES, NOISE_TARGETS
from sb3_rmbil.registry import Registry

#: Units of the state-error tolerances (``RMBILConfig.tol_unit``).
TOL_UNITS: Registry[str] = Registry(
    "tolerance unit",
    {
        "absolute": "squared normalized state units (the paper's epsilon)",
        "step": "a share of the mean squared one-step change of the normalized demonstrated state",
    },
)


#: Clocks of the Neural ODE (``RMBILConfig.time_unit``).
TIME_UNITS: Registry[str] = Registry(
    "time unit",
    {
        "period": "the sample period's own unit: f_theta is the derivative per second if the period is in seconds",
        "sample": "one sample, with f_theta's output scaled by the spread of one demonstrated step: the fit does "
        "not depend on the unit (or presence) of the sample period",
    },
)


class SamplePeriodWarning(UserWarning):
    """The sample period was left out with ``time_unit="period"``, where its unit changes the fit (issue #15)."""


def resolve_sample_period(sample_period: float | None, time_unit: str, stacklevel: int = 3) -> float:
    """Checks a model's ``sample_period`` and returns it, 1 (one sample is one time unit) when None.

    With ``time_unit="period"`` the unit of the period changes the fit (a fresh Hopper fit reached 0.84 with
    ``env.unwrapped.dt`` and 0.64 without), so leaving it out warns with a :class:`SamplePeriodWarning` that names both
    fixes; pass ``1.0`` to count time in samples on purpose. ``"sample"`` fits do not depend on it and do not warn.

    Args:
        sample_period: Time between two samples, or None.
        time_unit: The model's ``RMBILConfig.time_unit``.
        stacklevel: Passed to :func:`warnings.warn`, so that the warning names the caller's line.

    Raises:
        ValueError: For a period that is not a finite positive number.
    """
    if sample_period is None:
        if time_unit == "period":
            warnings.warn(
                SamplePeriodWarning(
                    'No sample_period with time_unit="period": one sample counts as one time unit, and the unit '
                    "changes the fit (on Hopper 0.64 without it, 0.84 with it). Pass sample_period=env.unwrapped.dt "
                    '(1.0 if your env counts time in samples), or time_unit="sample", whose fit does not depend on it.'
                ),
                stacklevel=stacklevel,
            )
        return 1.0
    if not (math.isfinite(sample_period) and sample_period > 0):
        raise ValueError(f"sample_period must be a finite positive number of seconds, got {sample_period}.")
    return float(sample_period)


@dataclass(frozen=True)
class RMBILConfig:
    """Every hyperparameter of RMBIL, with its default.

    An epoch is one pass over all training windows of the demonstrations, or ``windows_per_epoch`` windows when that
    is set. Each phase stops at its epoch cap or as soon
    as its epoch-mean loss is below its tolerance (Algorithm 1's ``epsilon`` and ``epsilon_r``), whichever comes first.

    Attributes:
        dynamics_hidden: Hidden widths of ``f_theta``.
        dynamics_structure: ``"mlp"`` (the paper) or ``"input_affine"`` (``a(x) + G(x) u``).
        controller_hidden: Hidden widths of ``pi_phi``.
        generator_hidden: Hidden widths of the CVAE encoder and decoder (of the action network with
            ``generator_kind="reachable"``).
        generator_kind: The reference generator (see ``sb3_rmbil.generator.GENERATORS``): ``"cvae"`` (the paper) or
            ``"reachable"`` (beyond it: the Neural ODE one sample ahead under an action a network proposes, trained
            on the demonstrated actions and next states; ``latent_dim`` and ``kl_weight`` then do nothing).
        activation: Hidden activation of all networks.
        latent_dim: Size of the CVAE latent ``z``.
        solver: torchdiffeq method (see ``sb3_rmbil.dynamics.SOLVERS``).
        rtol: Relative tolerance of adaptive solvers.
        atol: Absolute tolerance of adaptive solvers.
        substeps: Fixed-grid solver steps per sample interval.
        adjoint: Use the adjoint method for gradients.
        horizon: Prediction horizon ``tau`` of the dynamics and controller losses (paper: 4 to 25).
        batch_size: Windows per gradient step.
        dynamics_lr: Initial Adam learning rate of ``f_theta``.
        controller_lr: Initial Adam learning rate of ``pi_phi`` (phases 2 and 3).
        generator_lr: Adam learning rate of the CVAE.
        lr_decay: Multiplicative learning-rate decay ...
        lr_decay_every: ... applied every this many epochs.
        dynamics_epochs: Epoch cap of phase 1.
        controller_epochs: Epoch cap of phase 2.
        robust_epochs: Epoch cap of phase 3 (noise injection); 0 skips it.
        generator_epochs: Epoch cap of the CVAE.
        dynamics_tol: ``epsilon`` of phase 1.
        controller_tol: ``epsilon`` of phase 2.
        robust_tol: ``epsilon_r`` of phase 3.
        generator_tol: Tolerance of the CVAE loss.
        sigma_x: Noise standard deviation on the normalized internal state in phase 3 (on the normalized action with
            ``noise_target="action"``); 0 gives MBIL.
        noise_mode: Where the noise is drawn (see ``sb3_rmbil.noise_injection.NOISE_MODES``).
        noise_target: What the noise perturbs (see ``sb3_rmbil.noise_injection.NOISE_TARGETS``).
        gain: ``K_n`` used in training (and the policy's default gain at inference).
        kl_weight: Weight of the KL term of the CVAE loss.
        action_consistency: Weight of an optional auxiliary term ``||pi_phi - u_e||^2`` on the controller's actions
            along the expert's own states. This is beyond the paper, and 0 turns it off.
        generator_noise: Standard deviation of Gaussian noise on the CVAE's condition ``c`` in training (normalized
            units), with the clean next state as target: from a perturbed state the decoder then proposes a reference
            that leads back onto the demonstrations. A goal model's goal dimensions are not perturbed. Beyond the
            paper; 0 turns it off.
        dynamics_weight_decay: Decoupled weight decay (AdamW) of ``f_theta``, a regularizer of the dynamics.
        generator_weight_decay: Decoupled weight decay (AdamW) of the CVAE, a regularizer of the references.
        generator_action_consistency: Weight of an optional term ``||pi_phi(K_n (x_r - x), x) - u_e||^2`` in the
            CVAE's loss, with ``x_r`` its deterministic reference (``z = 0``, what the policy tracks) and the trained
            controller frozen: the deployed policy's actions on the expert's states are pulled toward the expert's,
            as BC's are, while the policy keeps its reference-and-tracking structure. Beyond the paper; 0 turns it
            off.
        generator_closed_loop_epochs: Epochs of a closed-loop refinement of the generator after its own phase: the
            deployed policy (the deterministic reference, the frozen controller at its training gain, clamped
            actions) is rolled out ``controller_horizon`` steps through the frozen Neural ODE from demonstrated
            states perturbed by ``generator_closed_loop_sigma``, and its state error to the demonstrated window is
            added to the generator's own loss. The references then lead back onto the demonstrations, as the
            controller's noise injection does for tracking. Beyond the paper; 0 (the paper) skips it, and the
            default preset runs 4.
        generator_closed_loop_sigma: Standard deviation of the perturbation of each window's first state in that
            refinement (normalized units; a goal model's goal dimensions are not perturbed).
        generator_closed_loop_lr: Learning rate of that refinement (it starts from the trained generator).
        generator_members: CVAEs trained together on the same batches, each from its own initial weights with its
            own loss; the policy tracks the mean of their references (:class:`~sb3_rmbil.generator.CVAEEnsemble`).
            Beyond the paper: one CVAE's training noise alone can make or break a fit. 1 (the paper) trains one.
        dynamics_members: Neural ODEs trained together in phase 1, each on every window from its own initial
            weights; in the controller phases each window is rolled out through one of them, so the controller is
            trained on several worlds that agree on the demonstrations and differ off them (where deterministic
            demonstrations leave what an action does unidentified). Beyond the paper; 1 (the paper) trains one.
            Phase 1 costs about this many times as much; the controller phases and inference do not.
        horizon_curriculum: Epochs over which the controller phases' horizon grows linearly from 1 to their full
            horizon (``controller_horizon``); 0 uses the full horizon from the first epoch.
        controller_horizon: Prediction horizon of the controller phases (2 and 3) and of their windows, or None for
            ``horizon``. Phase 1 keeps ``horizon``, so a longer controller horizon trains through the same Neural ODE
            (:attr:`controller_tau`). Beyond the paper, which uses one ``tau`` for both.
        windows_per_epoch: If set, an epoch is this many windows drawn with replacement, so its cost does not depend
            on the amount of data; None (the paper) makes an epoch one pass over all windows.
        max_grad_norm: Gradient-norm clipping of every phase, or None for none.
        validation_fraction: Share of each demonstration's steps held out, its tail, to measure each phase's loss
            on data it does not train on (:func:`~sb3_rmbil.dataset.split_heldout`; a demonstration whose head or
            tail would be shorter than ``horizon`` stays whole in training). 0 (the paper) trains on everything.
        patience: With held-out data, stop a phase after this many epochs without a held-out improvement, and keep
            the weights of its best held-out epoch (also at the epoch cap); 0 turns early stopping off.
        min_improvement: Relative decrease of the held-out loss that counts as an improvement for ``patience``.
        tol_unit: Unit of ``dynamics_tol``, ``controller_tol`` and ``robust_tol`` (see :data:`TOL_UNITS`):
            ``"absolute"`` (the paper: squared normalized state) or ``"step"`` (a share of the mean variance of one
            demonstrated step, so that a tolerance means the same on any system and sample period).
        time_unit: The Neural ODE's clock (see :data:`TIME_UNITS`): ``"period"`` (every preset so far: one interval
            lasts ``sample_period`` of the caller's time, so seconds and samples give different fits) or ``"sample"``
            (one interval lasts 1 and ``f_theta``'s output is scaled by the spread of one demonstrated step, so the
            fit is the same whatever unit ``sample_period`` is given in, or without it).
    """

    dynamics_hidden: tuple[int, ...] = (256, 256)
    dynamics_structure: str = "mlp"
    controller_hidden: tuple[int, ...] = (320, 320)
    generator_hidden: tuple[int, ...] = (320, 320)
    generator_kind: str = "cvae"
    activation: str = "elu"
    latent_dim: int = 8
    solver: str = "rk4"
    rtol: float = 1e-4
    atol: float = 1e-4
    substeps: int = 1
    adjoint: bool = False
    horizon: int = 10
    batch_size: int = 512
    dynamics_lr: float = 1e-3
    controller_lr: float = 1e-3
    generator_lr: float = 1e-3
    lr_decay: float = 0.5
    lr_decay_every: int = 100
    dynamics_epochs: int = 400
    controller_epochs: int = 180
    robust_epochs: int = 220
    generator_epochs: int = 1000
    dynamics_tol: float = 1e-4
    controller_tol: float = 1e-4
    robust_tol: float = 1e-4
    generator_tol: float = 1e-4
    sigma_x: float = 0.25
    noise_mode: str = "every_step"
    noise_target: str = "state"
    gain: float = 0.1
    kl_weight: float = 1.0
    action_consistency: float = 0.0
    generator_noise: float = 0.0
    dynamics_weight_decay: float = 0.0
    generator_weight_decay: float = 0.0
    generator_action_consistency: float = 0.0
    generator_closed_loop_epochs: int = 0
    generator_closed_loop_sigma: float = 0.2
    generator_closed_loop_lr: float = 1e-4
    generator_members: int = 1
    dynamics_members: int = 1
    horizon_curriculum: int = 0
    controller_horizon: int | None = None
    windows_per_epoch: int | None = None
    max_grad_norm: float | None = 10.0
    validation_fraction: float = 0.0
    patience: int = 0
    min_improvement: float = 1e-3
    tol_unit: str = "absolute"
    time_unit: str = "period"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # types first, so every check below compares numbers
            object.__setattr__(self, f.name, _checked_type(f.name, f.type, getattr(self, f.name)))
        SOLVERS.check(self.solver)
        ACTIVATIONS.check(self.activation)
        DYNAMICS_STRUCTURES.check(self.dynamics_structure)
        GENERATORS.check(self.generator_kind)
        NOISE_MODES.check(self.noise_mode)
        NOISE_TARGETS.check(self.noise_target)
        TOL_UNITS.check(self.tol_unit)
        TIME_UNITS.check(self.time_unit)
        if self.gain <= 0:
            raise ValueError(f"gain (K_n) must be > 0, got {self.gain}; the paper trains with 0.1.")
        if self.sigma_x < 0:
            raise ValueError(f"sigma_x must be >= 0, got {self.sigma_x}; use 0 for MBIL.")
        for names, low, strict in _RANGES:
            for name in names:
                value = getattr(self, name)
                if value is not None and (value <= low if strict else value < low):
                    raise ValueError(f"{name} must be {'>' if strict else '>='} {low}, got {value}.")
        if not 0 < self.lr_decay <= 1:
            raise ValueError(f"lr_decay must be in (0, 1], got {self.lr_decay}.")
        if self.dynamics_members > 1 and self.generator_kind == "reachable":
            raise ValueError(
                "generator_kind='reachable' steps one Neural ODE, and dynamics_members > 1 trains several: use "
                "dynamics_members=1 with it, or generator_kind='cvae'."
            )
        if not 0 <= self.validation_fraction < 1:
            raise ValueError(f"validation_fraction must be in [0, 1), got {self.validation_fraction}.")

    @property
    def controller_tau(self) -> int:
        """The controller phases' horizon: ``controller_horizon``, or ``horizon`` where it is None."""
        return self.horizon if self.controller_horizon is None else self.controller_horizon

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable view (tuples become lists)."""
        return dataclasses.asdict(self)


#: Bounds of the numeric fields: ``(names, lower bound, strict)``; None (where allowed) is not checked.
_RANGES: tuple[tuple[tuple[str, ...], float, bool], ...] = (
    (("dynamics_lr", "controller_lr", "generator_lr", "rtol", "atol", "max_grad_norm"), 0, True),
    (("generator_closed_loop_lr",), 0, True),
    (("horizon", "controller_horizon", "batch_size", "latent_dim", "substeps", "lr_decay_every"), 1, False),
    (("windows_per_epoch", "generator_members", "dynamics_members"), 1, False),
    (("dynamics_epochs", "controller_epochs", "robust_epochs", "generator_epochs", "horizon_curriculum"), 0, False),
    (("dynamics_tol", "controller_tol", "robust_tol", "generator_tol", "kl_weight"), 0, False),
    (("action_consistency", "generator_noise", "dynamics_weight_decay", "patience", "min_improvement"), 0, False),
    (("generator_weight_decay", "generator_action_consistency", "generator_closed_loop_epochs"), 0, False),
    (("generator_closed_loop_sigma",), 0, False),
)

#: What a value of each annotated type must be, for messages, with an example.
_TYPE_HINTS = {
    "int": "an integer",
    "float": "a number",
    "str": "a string",
    "bool": "True or False",
    "tuple[int, ...]": "a sequence of layer widths, e.g. (256, 256)",
    "int | None": "an integer or None",
    "float | None": "a number or None",
}


def _checked_type(name: str, annotation: str, value: Any) -> Any:
    """``value`` if it fits ``annotation`` (layer widths as a tuple of ints); raises ``TypeError`` naming the fix."""
    is_int = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    is_number = is_int or (isinstance(value, (float, np.floating)) and math.isfinite(value))
    if annotation.endswith("| None") and value is None:
        return None
    kind = annotation.removesuffix(" | None")
    if kind == "int" and is_int:
        return int(value)
    if kind == "float" and is_number:
        return float(value)
    if kind == "str" and isinstance(value, str) or kind == "bool" and isinstance(value, (bool, np.bool_)):
        return value
    if kind == "tuple[int, ...]" and isinstance(value, (list, tuple)):
        widths = [_checked_type(name, "int", w) for w in value]
        if all(w >= 1 for w in widths):
            return tuple(widths)
    raise TypeError(f"{name} must be {_TYPE_HINTS[annotation]}, got {value!r} ({type(value).__name__}).")


#: Fields that shape the networks: a trained model cannot take other values (see :meth:`sb3_rmbil.RMBIL.with_settings`).
ARCHITECTURE_FIELDS: tuple[str, ...] = (
    "dynamics_hidden",
    "dynamics_structure",
    "controller_hidden",
    "generator_hidden",
    "generator_kind",
    "activation",
    "latent_dim",
    "generator_members",
    "dynamics_members",
)

#: Every field of :class:`RMBILConfig`: the hyperparameters a preset or a keyword can set.
CONFIG_FIELDS: frozenset[str] = frozenset(f.name for f in dataclasses.fields(RMBILConfig))

#: Fields that say how the trained Neural ODE is integrated: changing them changes the model the controller was
#: trained through, so a reused Neural ODE keeps them.
INTEGRATION_FIELDS: tuple[str, ...] = ("solver", "rtol", "atol", "substeps", "adjoint", "time_unit")

#: Fields that shape phase 1 (the Neural ODE). Two fits with the same data, seed and these fields train the same
#: dynamics model, whatever their controller, noise and generator settings (:meth:`sb3_rmbil.RMBIL.from_parts`).
DYNAMICS_FIELDS: tuple[str, ...] = (
    "dynamics_hidden",
    "dynamics_structure",
    "dynamics_members",
    "activation",
    *INTEGRATION_FIELDS,
    "horizon",
    "batch_size",
    "dynamics_lr",
    "lr_decay",
    "lr_decay_every",
    "dynamics_epochs",
    "dynamics_tol",
    "tol_unit",
    "dynamics_weight_decay",
    "windows_per_epoch",
    "max_grad_norm",
    "validation_fraction",
    "patience",
    "min_improvement",
)


#: The ``"rk4"`` preset: the default until issue #14 (see :data:`PRESETS`).
_RK4: dict[str, Any] = dict(
    dynamics_hidden=(256, 256),
    solver="rk4",
    horizon=10,
    batch_size=512,
    dynamics_lr=1e-3,
    windows_per_epoch=20480,
    dynamics_epochs=60,
    controller_epochs=25,
    robust_epochs=15,
    generator_epochs=40,
    lr_decay_every=20,
    action_consistency=1.0,
    sigma_x=0.01,
    noise_mode="every_step",
    gain=0.1,
)

#: The ``"default"`` preset (see :data:`PRESETS`).
_DEFAULT: dict[str, Any] = dict(
    _RK4,
    solver="euler",
    tol_unit="step",
    dynamics_tol=0.01,
    controller_tol=0.01,
    robust_tol=0.01,
    generator_action_consistency=1.0,
    generator_closed_loop_epochs=4,
)

#: Named presets: each is a set of overrides of :class:`RMBILConfig`'s defaults.
PRESETS: Registry[dict[str, Any]] = Registry(
    "preset",
    {
        # Table 3 of the appendix, exactly. torchdiffeq 0.2.5 has no adaptive "adams"; dopri5 is the adaptive stand-in.
        "paper": dict(
            dynamics_hidden=(800, 800),
            controller_hidden=(320, 320),
            generator_hidden=(320, 320),
            activation="elu",
            latent_dim=8,
            solver="dopri5",
            rtol=1e-4,
            atol=1e-4,
            horizon=10,
            batch_size=2048,
            dynamics_lr=1e-2,
            controller_lr=1e-3,
            generator_lr=1e-3,
            lr_decay=0.5,
            lr_decay_every=100,
            dynamics_epochs=400,
            controller_epochs=180,
            robust_epochs=220,
            generator_epochs=1000,
            dynamics_tol=1e-4,
            controller_tol=1e-4,
            robust_tol=1e-4,
            sigma_x=0.25,
            noise_mode="every_step",
            gain=0.1,
        ),
        # Sized for 2 CPU cores by measurement on Hopper-v4 (README, "Making RMBIL imitate on Hopper"): a 256-wide
        # model, epochs of a fixed 20480 windows, and the auxiliary action-consistency term (beyond the paper). Since
        # the speed issue (#14; docs/results.md, "Whole fits beside BC") it integrates with Euler at the sample period
        # (the Neural ODE's multi-step error equals RK4's there, at a quarter of the cost), and its phases stop at 1 %
        # of a demonstrated step's variance. Every demonstration is trained on whole: holding out the last tenth of
        # each (validation_fraction=0.1, best-epoch restore) made 3 of 6 Hopper fits fail where none of those seeds
        # fails without it (benchmarks/results/hopper_fast_noval). Since issue #15 the CVAE's loss also pulls the
        # deployed policy's actions toward the expert's (generator_action_consistency=1; docs/results.md, "The policy's
        # actions in the CVAE's loss"): on the same Neural ODEs and controllers it lifted Hopper and Walker2d fits
        # and the deterministic swing-up. Runs of benchmarks/results made before that change have 0 in their records.
        # Since a later session of issue #15 the CVAE is then refined in closed loop through the frozen Neural ODE and
        # controller (generator_closed_loop_epochs=4; docs/results.md, "The reference near upright"): it lifted the
        # deterministic swing-up from 0.943 to 0.963 and left Hopper level on its tuning seeds at 5 and 50
        # demonstrations (benchmarks/results/hopper_closed_loop). Runs and files made before it have 0.
        "default": dict(_DEFAULT),
        # The default before issue #14: RK4, absolute tolerances (no Hopper phase reaches 1e-4), about twice the cost. The
        # runs of benchmarks/results made before that change used it under the name "default".
        "rk4": dict(_RK4),
        "tiny": dict(
            dynamics_hidden=(64, 64),
            controller_hidden=(64, 64),
            generator_hidden=(64, 64),
            latent_dim=2,
            horizon=5,
            batch_size=256,
            dynamics_lr=3e-3,
            controller_lr=3e-3,
            generator_lr=3e-3,
            dynamics_epochs=20,
            controller_epochs=10,
            robust_epochs=5,
            generator_epochs=10,
            lr_decay_every=10,
            sigma_x=0.05,
            noise_mode="initial",
        ),
    },
)


def make_config(preset: str = "default", **overrides: Any) -> RMBILConfig:
    """Builds the configuration of a named preset with keyword overrides.

    Raises:
        ValueError: For an unknown preset name.
        TypeError: For an override that is not a field of :class:`RMBILConfig`.
    """
    base = PRESETS.get(preset)
    check_fields(overrides)
    return RMBILConfig(**{**base, **overrides})


def check_fields(overrides: dict[str, Any]) -> None:
    """Raises ``TypeError`` listing the valid names if a key of ``overrides`` is not a field of :class:`RMBILConfig`."""
    unknown = sorted(set(overrides) - CONFIG_FIELDS)
    if unknown:
        raise TypeError(f"Unknown RMBIL hyperparameter(s) {unknown}; valid names are {sorted(CONFIG_FIELDS)}.")
