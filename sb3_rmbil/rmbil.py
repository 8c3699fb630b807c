"""RMBIL: Robust Model-Based Imitation Learning using Neural ODE (Lin et al., ICRA 2021), Algorithm 1.

Paper: https://arxiv.org/abs/2104.01178 (appendix: https://github.com/haochihlin/ICRA2021/blob/master/Appendix.pdf).

The trainer learns from expert state-action trajectories alone, with no interaction with the environment or the expert:

1. **Dynamics** (phase 1): the actuated Neural ODE ``f_theta`` on windows of ``tau`` steps (``sb3_rmbil.dynamics``).
2. **NDI controller** (phase 2): ``pi_phi`` trained in closed loop through the frozen ``f_theta`` to track the expert's
   states (``sb3_rmbil.controller``, Prop. 3.1).
3. **Robust refinement** (phase 3): the same with Gaussian noise ``sigma_x`` on the internal state
   (``sb3_rmbil.noise_injection``, Prop. 3.2). ``sigma_x = 0`` gives MBIL.
4. **CVAE generator**: proposes the next reference state (``sb3_rmbil.generator``, Eq. (20)); beyond the paper,
   ``generator_kind="reachable"`` proposes the Neural ODE's next state under a learned action instead.
5. Beyond the paper, a **closed-loop refinement of the generator** (``generator_closed_loop_epochs``; off by default):
   the deployed policy rolled out through the frozen model from perturbed demonstrated states
   (``sb3_rmbil.generator_training``).

Its :attr:`RMBIL.policy` is an SB3 policy running decoder + controller only (``sb3_rmbil.policies``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from imitation.algorithms import base as algo_base
from imitation.data import types
from imitation.util import logger as imit_logger
from stable_baselines3.common.utils import get_device

from sb3_rmbil import goals
from sb3_rmbil.controller import NDIController, closed_loop_rollout, implied_action_mse
from sb3_rmbil.dataset import (
    WindowDataset,
    action_excitation,
    check_box,
    normalized_step_std,
    phase_windows,
    validate_demonstrations,
    warn_if_unidentifiable,
)
from sb3_rmbil.dynamics import ActuatedNeuralODE
from sb3_rmbil.generator import Generator, make_generator, set_statistics
from sb3_rmbil.generator_training import GeneratorTrainingMixin
from sb3_rmbil.model_file import ModelFileMixin
from sb3_rmbil.noise_injection import StateNoiseInjection, goal_exempt
from sb3_rmbil.normalization import Normalizer
from sb3_rmbil.policies import RMBILPolicy
from sb3_rmbil.presets import RMBILConfig, make_config, resolve_sample_period
from sb3_rmbil.reuse import ReuseMixin
from sb3_rmbil.training import Phase, PhaseResult, PhaseRunner, frozen, heldout_loss, quiet_logger


class RMBIL(GeneratorTrainingMixin, ModelFileMixin, ReuseMixin, algo_base.DemonstrationAlgorithm[types.Transitions]):
    """Robust Model-Based Imitation Learning from state-action demonstrations, with the API of ``imitation``'s BC.

    Example:
        >>> from sb3_rmbil import RMBIL, demos
        >>> model = RMBIL(demos.load("Hopper-v4", n_episodes=10), sample_period=0.008).learn()  # Hopper-v4: dt
        >>> action, _ = model.policy.predict(obs, deterministic=True)

    Args:
        demonstrations: A sequence of :class:`imitation.data.types.Trajectory` (optional here; see
            :meth:`set_demonstrations`). Each needs at least ``horizon`` transitions.
        observation_space: A 1-D ``Box``, or a goal-conditioned ``Dict`` of gymnasium-robotics (``observation``,
            ``achieved_goal``, ``desired_goal``; demonstrations with imitation ``DictObs``, see :mod:`sb3_rmbil.goals`).
            Inferred when None, as ``Box(-inf, inf, (obs_dim,))`` or from the ``DictObs`` keys.
        action_space: A 1-D ``Box``. Inferred when None as the box spanned by the demonstrated actions; pass the
            env's own space to clip to its real limits instead.
        rng: Random generator for batch sampling and initialisation; a fresh one when None.
        device: Torch device, ``"auto"`` picks CUDA when available.
        custom_logger: An imitation ``HierarchicalLogger``; per-epoch losses are recorded under ``rmbil/...``.
        preset: Name of a preset of :data:`sb3_rmbil.presets.PRESETS` (``"default"``, ``"paper"``, ``"tiny"``).
        sample_period: Time between two samples, e.g. ``env.unwrapped.dt``. When None, one sample is one time unit.
            With ``time_unit="period"`` its unit changes the fit, so leaving it out warns
            (:class:`~sb3_rmbil.presets.SamplePeriodWarning`). With ``time_unit="sample"`` the fit is the same with it,
            without it, or in any unit.
        **hyperparameters: Overrides of any field of :class:`sb3_rmbil.presets.RMBILConfig`.

    Raises:
        TypeError: For spaces other than a 1-D Box or a goal-conditioned Dict, non-trajectory data, DictObs data for a
            flat model (or the reverse) or an unknown hyperparameter.
        ValueError: For an unknown preset or solver, ``K_n <= 0``, or bad demonstrations.
    """

    def __init__(
        self,
        demonstrations: Sequence[types.Trajectory] | None = None,
        *,
        observation_space: spaces.Box | spaces.Dict | None = None,
        action_space: spaces.Box | None = None,
        rng: np.random.Generator | None = None,
        device: str | torch.device = "auto",
        custom_logger: imit_logger.HierarchicalLogger | None = None,
        preset: str = "default",
        sample_period: float | None = None,
        **hyperparameters: Any,
    ) -> None:
        self.config: RMBILConfig = make_config(preset, **hyperparameters)
        self.preset = preset
        self.sample_period = resolve_sample_period(sample_period, self.config.time_unit)
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise TypeError(
                f"rng must be a numpy.random.Generator (as in imitation), e.g. rng=np.random.default_rng(0), "
                f"got {type(rng).__name__}."
            )
        self.rng = rng if rng is not None else np.random.default_rng()
        self.device = get_device(device)
        #: The goal-conditioned ``Dict`` space of a goal task (:mod:`sb3_rmbil.goals`), else None; the networks then
        #: work on the flat ``observation_space`` ``[observation, desired_goal]``.
        self.goal_space: spaces.Dict | None = None
        if isinstance(observation_space, spaces.Dict):
            self.goal_space = goals.check_goal_space(observation_space)
            observation_space = goals.flat_space(observation_space)
        self.observation_space = observation_space
        self.action_space = action_space
        self._torch_gen = torch.Generator(device=self.device).manual_seed(int(self.rng.integers(2**31)))
        self._data: WindowDataset | None = None
        self._val: WindowDataset | None = None  # held-out windows (validation_fraction), None without
        self._ctrl_data: WindowDataset | None = None  # the same, with windows of the controller phases' horizon
        self._ctrl_val: WindowDataset | None = None
        self._fitted_statistics = False
        self._policy: RMBILPolicy | None = None
        self._goal_policy: goals.GoalConditionedPolicy | None = None
        self.history: list[PhaseResult] = []
        self._curriculum_horizon: int | None = None  # set by the controller phase's horizon curriculum
        self._reused_dynamics: PhaseResult | None = None  # set by from_parts: phase 1 of the model it came from
        self._trajectories: list[types.Trajectory] = []
        self.action_excitation: float | None = None  # of the demonstrations set (dataset.action_excitation)
        if observation_space is not None and action_space is not None:
            self._build(observation_space, action_space)
        super().__init__(demonstrations=demonstrations, custom_logger=custom_logger or quiet_logger())
        self._runner = PhaseRunner(self._torch_gen)

    def __setstate__(self, state: dict[str, Any]) -> None:
        # imitation's __setstate__ would attach a fresh stdout logger (and a new folder in the temp dir, with log files)
        # to copies: keep copies as quiet as the original.
        super().__setstate__({**state, "_logger": quiet_logger()})

    # ------------------------------------------------------------------ setup
    def _build(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.observation_space = check_box(observation_space, "observation space")
        self.action_space = check_box(action_space, "action space")
        n, m, cfg = self.observation_space.shape[0], self.action_space.shape[0], self.config
        torch.manual_seed(int(self.rng.integers(2**31)))
        self.obs_normalizer = Normalizer(n).to(self.device)
        self.act_normalizer = Normalizer(m).to(self.device)
        self.dynamics = ActuatedNeuralODE(
            n,
            m,
            hidden=cfg.dynamics_hidden,
            activation=cfg.activation,
            structure=cfg.dynamics_structure,
            solver=cfg.solver,
            rtol=cfg.rtol,
            atol=cfg.atol,
            substeps=cfg.substeps,
            adjoint=cfg.adjoint,
            time_scale=self.sample_period if cfg.time_unit == "sample" else 1.0,
            static_dims=goals.goal_dim(self.goal_space) if self.goal_space is not None else 0,
            members=cfg.dynamics_members,
        ).to(self.device)
        self.controller = NDIController(n, m, cfg.controller_hidden, cfg.activation, cfg.gain).to(self.device)
        self.generator: Generator = make_generator(
            cfg.generator_kind,
            cfg.generator_members,
            n,
            m,
            self.dynamics,
            self.sample_period,
            cfg.generator_hidden,
            cfg.activation,
            cfg.latent_dim,
        ).to(self.device)
        self._policy = RMBILPolicy(
            self.observation_space,
            self.action_space,
            self.controller,
            self.generator,
            self.obs_normalizer,
            self.act_normalizer,
            gain=cfg.gain,
        ).to(self.device)
        if self.goal_space is not None:
            self._goal_policy = goals.GoalConditionedPolicy(self.goal_space, self._policy)

    def set_demonstrations(self, demonstrations: Sequence[types.Trajectory]) -> None:
        """Validates and stores the demonstrations.

        The normalization statistics (and the controller's and generator's input scales) are estimated from the first
        demonstrations set and then kept, so that trained networks stay valid if the data is later replaced.

        Raises:
            TypeError: For data that is not a sequence of trajectories, or non-Box spaces.
            ValueError: For too-short trajectories, shapes that disagree with the spaces, or NaN/inf values.
        """
        demonstrations, self.goal_space = goals.flatten_demonstrations(
            demonstrations, self.goal_space, flat_model=self.observation_space is not None and self.goal_space is None
        )
        trajs, obs_space, act_space = validate_demonstrations(
            demonstrations, max(self.config.horizon, self.config.controller_tau), self.observation_space, self.action_space
        )
        if self._policy is None:
            self._build(obs_space, act_space)
        if not self._fitted_statistics:
            self._fit_statistics(trajs)
        self.action_excitation = action_excitation(trajs)
        # Pointed at the caller of RMBIL(...): this frame, DemonstrationAlgorithm.__init__, RMBIL.__init__, the caller.
        warn_if_unidentifiable(self.action_excitation, stacklevel=4)
        self._build_windows(trajs)

    def _build_windows(self, trajs: list[types.Trajectory]) -> None:
        """The training and held-out windows of validated, flat ``trajs`` (kept, to rebuild them for new settings)."""
        self._trajectories, cfg = trajs, self.config
        self._data, self._val, self._ctrl_data, self._ctrl_val = phase_windows(
            trajs,
            cfg.validation_fraction,
            cfg.horizon,
            cfg.controller_tau,
            self.obs_normalizer,
            self.act_normalizer,
            self.device,
        )

    @torch.no_grad()
    def _fit_statistics(self, trajs: Sequence[types.Trajectory]) -> None:
        obs = torch.as_tensor(np.concatenate([np.asarray(t.obs, np.float32) for t in trajs]), device=self.device)
        acts = torch.as_tensor(np.concatenate([np.asarray(t.acts, np.float32) for t in trajs]), device=self.device)
        self.obs_normalizer.fit(obs)
        self.act_normalizer.fit(acts)
        step_std = normalized_step_std(trajs, self.obs_normalizer, self.device)  # the scale of x_r - x
        set_statistics(self.generator, step_std, self.normalized_action_bounds())
        self.controller.step_scale.copy_(step_std)
        if self.config.time_unit == "sample":
            self.dynamics.output_scale.copy_(step_std)
        self._fitted_statistics = True

    @property
    def policy(self) -> RMBILPolicy | goals.GoalConditionedPolicy:
        """The inference policy (an SB3 ``BasePolicy``): CVAE decoder + robust NDI controller; behind the env's
        ``Dict`` space for a goal-conditioned task."""
        if self._policy is None:
            raise RuntimeError("RMBIL has no networks yet: pass demonstrations (or both spaces) first.")
        return self._goal_policy or self._policy

    def _require_data(self) -> WindowDataset:
        if self._data is None:
            raise RuntimeError("No demonstrations: call set_demonstrations() or pass them to RMBIL(...) first.")
        return self._data

    def normalized_action_bounds(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The action space's ``(low, high)`` in the normalized units the networks act in, or None when a bound is
        infinite (then nothing is clamped)."""
        low = torch.as_tensor(self.action_space.low, device=self.device)
        high = torch.as_tensor(self.action_space.high, device=self.device)
        if not (torch.all(torch.isfinite(low)) and torch.all(torch.isfinite(high))):
            return None
        return self.act_normalizer(low), self.act_normalizer(high)

    # ------------------------------------------------------------------ phases
    def _run(self, phase: Phase, progress_bar: bool) -> PhaseResult:
        result = self._runner.run(phase, self.config, self.logger, progress_bar)
        self.history.append(result)
        return result

    def _tracking_loss(
        self, batch: torch.Tensor, noise: StateNoiseInjection | None, data: WindowDataset | None = None
    ) -> torch.Tensor:
        """``L_phi(tau)`` (``L'_phi(tau)`` with noise) plus the optional action-consistency term, on the training
        windows ``batch`` (or those of ``data``)."""
        cfg = self.config
        self._require_data()
        data = data or self._ctrl_data
        horizon = cfg.controller_tau if data is self._ctrl_val else self._controller_horizon
        states, actions = data.windows(batch, horizon)
        pred, _ = closed_loop_rollout(
            self.dynamics,
            self.controller,
            states[:, 0],
            states[:, 1:],
            cfg.gain,
            self.sample_period,
            noise=noise,
            action_bounds=self.normalized_action_bounds(),
        )
        loss = torch.mean((pred - states[:, 1:]) ** 2)
        if cfg.action_consistency > 0:
            loss = loss + cfg.action_consistency * implied_action_mse(
                self.controller, states[:, :-1], states[:, 1:], actions, cfg.gain
            )
        return loss

    @property
    def _controller_horizon(self) -> int:
        return self._curriculum_horizon or self.config.controller_tau

    def _curriculum(self, epoch: int) -> None:
        """Horizon of the controller phases at ``epoch``: grows from 1 to ``controller_tau`` over ``horizon_curriculum``."""
        tau, ramp = self.config.controller_tau, self.config.horizon_curriculum
        self._curriculum_horizon = tau if ramp == 0 else min(tau, 1 + (tau - 1) * epoch // ramp)

    def _controller_phase(self, name: str, n_epochs: int, tol: float, noise: StateNoiseInjection | None) -> Phase:
        self._require_data()
        return Phase(
            name,
            self.controller,
            self.config.controller_lr,
            n_epochs,
            tol * self._tol_scale,
            self._ctrl_data.starts,
            lambda batch: self._tracking_loss(batch, noise),
            diagnostics=self._controller_diagnostics,
            on_epoch=self._curriculum if noise is None else None,
            may_stop=lambda: self._controller_horizon == self.config.controller_tau,  # no early stop mid-curriculum
            validation=heldout_loss(
                self._ctrl_val and self._ctrl_val.starts,
                lambda batch, gen: self._tracking_loss(batch, noise and noise.drawn_by(gen), self._ctrl_val),
                self.config.batch_size,
            ),
        )

    def train_dynamics(self, n_epochs: int | None = None, progress_bar: bool = True) -> PhaseResult:
        """Phase 1: fits ``f_theta`` to the multi-step state error ``L_theta(tau)`` (Algorithm 1, lines 1-7).

        A model built with :meth:`from_parts` has a trained Neural ODE already: with ``n_epochs=None`` this phase is
        then recorded as ``"reused"`` and trains nothing (pass ``n_epochs`` to fine-tune it).
        """
        data, cfg = self._require_data(), self.config
        if n_epochs is None and self._reused_dynamics is not None:
            result = dataclasses.replace(self._reused_dynamics, status="reused", seconds=0.0)
            self.history.append(result)
            return result

        def loss_fn(batch: torch.Tensor, windows: WindowDataset = data) -> torch.Tensor:
            states, actions = map(self.dynamics.tile, windows.windows(batch, cfg.horizon))  # every member, every window
            pred = self.dynamics.rollout(states[:, 0], actions, self.sample_period)
            return torch.mean((pred[:, 1:] - states[:, 1:]) ** 2)

        phase = Phase(
            "dynamics",
            self.dynamics,
            cfg.dynamics_lr,
            cfg.dynamics_epochs if n_epochs is None else n_epochs,
            cfg.dynamics_tol * self._tol_scale,
            data.starts,
            loss_fn,
            weight_decay=cfg.dynamics_weight_decay,
            validation=heldout_loss(self._val and self._val.starts, lambda b, _: loss_fn(b, self._val), cfg.batch_size),
        )
        return self._run(phase, progress_bar)

    def train_controller(self, n_epochs: int | None = None, progress_bar: bool = True) -> PhaseResult:
        """Phase 2: trains ``pi_phi`` in closed loop through the frozen dynamics (Algorithm 1, lines 8-12)."""
        cfg = self.config
        n_epochs = cfg.controller_epochs if n_epochs is None else n_epochs
        with frozen([self.dynamics]):
            try:
                return self._run(self._controller_phase("controller", n_epochs, cfg.controller_tol, None), progress_bar)
            finally:
                self._curriculum_horizon = None

    def train_robust(self, n_epochs: int | None = None, progress_bar: bool = True) -> PhaseResult:
        """Phase 3: refines ``pi_phi`` with noise ``sigma_x`` on the internal state (Algorithm 1, lines 13-17).

        With ``sigma_x = 0`` the phase is skipped: that is MBIL. A goal-conditioned model's goal dimensions are not
        perturbed. With ``noise_target="action"`` the noise is on the normalized action the model integrates.
        """
        cfg = self.config
        self._require_data()
        n_epochs = 0 if cfg.sigma_x == 0 else (cfg.robust_epochs if n_epochs is None else n_epochs)
        sigma = (
            cfg.sigma_x
            if cfg.noise_target == "action"
            else goal_exempt(cfg.sigma_x, self.observation_space.shape[0], self.dynamics.static_dims, self.device)
        )
        noise = StateNoiseInjection(sigma, cfg.noise_mode, cfg.noise_target, generator=self._torch_gen)
        with frozen([self.dynamics]):
            return self._run(self._controller_phase("robust", n_epochs, cfg.robust_tol, noise), progress_bar)

    @property
    def _tol_scale(self) -> float:
        """What a state-error tolerance is multiplied by: 1, or with ``tol_unit="step"`` the mean variance of one
        demonstrated step of the normalized state."""
        if self.config.tol_unit == "absolute":
            return 1.0
        return float(torch.mean(self.controller.step_scale**2))

    @torch.no_grad()
    def _diagnostic_batch(self, size: int = 2048) -> torch.Tensor:
        data = self._require_data()
        gen = torch.Generator(device=self.device).manual_seed(12345)
        return data.starts[torch.randint(len(data.starts), (min(size, len(data.starts)),), generator=gen, device=self.device)]

    @torch.no_grad()
    def _controller_diagnostics(self) -> dict[str, float]:
        """Implied action error: the controller's actions on the expert's states against the expert's actions."""
        states, actions = self._require_data().windows(self._diagnostic_batch(), 1)
        mse = implied_action_mse(self.controller, states[:, 0], states[:, 1], actions[:, 0], self.config.gain)
        return {"rmbil/implied_action_mse": mse.item()}

    def train(
        self,
        *,
        dynamics_epochs: int | None = None,
        controller_epochs: int | None = None,
        robust_epochs: int | None = None,
        generator_epochs: int | None = None,
        generator_closed_loop_epochs: int | None = None,
        progress_bar: bool = True,
    ) -> list[PhaseResult]:
        """Runs Algorithm 1 (dynamics, controller, robust refinement), fits the generator and, with
        ``generator_closed_loop_epochs > 0``, refines it in closed loop (a fifth :class:`PhaseResult`; none at 0).

        Args:
            dynamics_epochs: Epoch cap of phase 1; the config's when None.
            controller_epochs: Epoch cap of phase 2; the config's when None.
            robust_epochs: Epoch cap of phase 3; the config's when None.
            generator_epochs: Epoch cap of the CVAE; the config's when None.
            generator_closed_loop_epochs: Epochs of the generator's closed-loop refinement; the config's when None.
            progress_bar: Show one progress bar per phase.

        Returns:
            One :class:`PhaseResult` per phase.
        """
        results = [
            self.train_dynamics(dynamics_epochs, progress_bar),
            self.train_controller(controller_epochs, progress_bar),
            self.train_robust(robust_epochs, progress_bar),
            self.train_generator(generator_epochs, progress_bar),
        ]
        refine = (
            self.config.generator_closed_loop_epochs if generator_closed_loop_epochs is None else generator_closed_loop_epochs
        )
        if refine > 0:  # an optional step: a fit without it records the paper's four phases, as before it existed
            results.append(self.train_generator_closed_loop(refine, progress_bar))
        return results

    def learn(self, progress_bar: bool = True, **epochs: int | None) -> RMBIL:
        """SB3-style alias of :meth:`train` that returns self, so ``RMBIL(demos).learn()`` works."""
        self.train(progress_bar=progress_bar, **epochs)
        return self

    def log_metrics(self, metrics: dict[str, float]) -> None:
        """Records ``metrics`` through this model's logger (one dump, after the training epochs logged so far)."""
        for key, value in metrics.items():
            self.logger.record(key, value)
        self.logger.dump(self._runner.logged_epochs)
