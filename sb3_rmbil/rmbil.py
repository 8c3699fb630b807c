"""RMBIL: Robust Model-Based Imitation Learning using Neural ODE (Lin et al., ICRA 2021), Algorithm 1.

Paper: https://arxiv.org/abs/2104.01178 (appendix: https://github.com/haochihlin/ICRA2021/blob/master/Appendix.pdf).

The trainer learns from expert state-action trajectories alone, with no interaction with the environment or the expert:

1. **Dynamics** (phase 1): the actuated Neural ODE ``f_theta`` on windows of ``tau`` steps (``sb3_rmbil.dynamics``).
2. **NDI controller** (phase 2): ``pi_phi`` trained in closed loop through the frozen ``f_theta`` to track the expert's
   states (``sb3_rmbil.controller``, Prop. 3.1).
3. **Robust refinement** (phase 3): the same with Gaussian noise ``sigma_x`` on the internal state
   (``sb3_rmbil.noise_injection``, Prop. 3.2). ``sigma_x = 0`` gives MBIL.
4. **CVAE generator**: proposes the next reference state (``sb3_rmbil.generator``, Eq. (20)).

Its :attr:`RMBIL.policy` is an SB3 policy running decoder + controller only (``sb3_rmbil.policies``).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import tqdm
from gymnasium import spaces
from imitation.algorithms import base as algo_base
from imitation.data import types
from imitation.util import logger as imit_logger
from stable_baselines3.common.utils import get_device
from torch import nn

from sb3_rmbil import diagnostics
from sb3_rmbil.controller import NDIController, closed_loop_rollout
from sb3_rmbil.data import WindowDataset, check_box, validate_demonstrations
from sb3_rmbil.dynamics import ActuatedNeuralODE
from sb3_rmbil.generator import CVAEGenerator
from sb3_rmbil.noise_injection import StateNoiseInjection
from sb3_rmbil.normalization import Normalizer
from sb3_rmbil.policies import RMBILPolicy
from sb3_rmbil.presets import RMBILConfig, make_config
from sb3_rmbil.save_util import box_from_json, box_to_json, load_archive, save_archive

_FORMAT = "sb3_rmbil.RMBIL"
#: A phase is stopped as diverged when its epoch loss exceeds this multiple of its first epoch's loss.
DIVERGENCE_FACTOR = 1e3


@dataclass
class PhaseResult:
    """What one training phase did.

    Attributes:
        phase: ``"dynamics"``, ``"controller"``, ``"robust"`` or ``"generator"``.
        epochs: Epochs completed.
        loss: Epoch-mean loss of the last good epoch (``nan`` if none).
        status: ``"converged"`` (loss below tolerance), ``"max_epochs"``, ``"diverged"`` or ``"skipped"``.
        seconds: Wall-clock time.
        batches: Gradient steps taken.
        metrics: Last logged diagnostics of the phase.
    """

    phase: str
    epochs: int
    loss: float
    status: str
    seconds: float
    batches: int
    metrics: dict[str, float] = dataclasses.field(default_factory=dict)


class RMBIL(algo_base.DemonstrationAlgorithm[types.Transitions]):
    """Robust Model-Based Imitation Learning from state-action demonstrations, with the API of ``imitation``'s BC.

    Example:
        >>> from sb3_rmbil import RMBIL, demos
        >>> model = RMBIL(demos.load("Hopper-v4", n_episodes=10)).learn()
        >>> action, _ = model.policy.predict(obs, deterministic=True)

    Args:
        demonstrations: A sequence of :class:`imitation.data.types.Trajectory` (optional here; see
            :meth:`set_demonstrations`). Each needs at least ``horizon`` transitions.
        observation_space: A 1-D ``Box``. Inferred when None as ``Box(-inf, inf, (obs_dim,))``.
        action_space: A 1-D ``Box``. Inferred when None as the box spanned by the demonstrated actions; pass the
            env's own space to clip to its real limits instead.
        rng: Random generator for batch sampling and initialisation; a fresh one when None.
        device: Torch device, ``"auto"`` picks CUDA when available.
        custom_logger: An imitation ``HierarchicalLogger``; per-epoch losses are recorded under ``rmbil/...``.
        preset: Name of a preset of :data:`sb3_rmbil.presets.PRESETS` (``"default"``, ``"paper"``, ``"tiny"``).
        sample_period: Time between two samples, e.g. ``env.unwrapped.dt``. When None, one sample is one time unit:
            for a learned vector field this only rescales ``f_theta``.
        **hyperparameters: Overrides of any field of :class:`sb3_rmbil.presets.RMBILConfig`.

    Raises:
        TypeError: For non-Box spaces, non-trajectory data or an unknown hyperparameter.
        ValueError: For an unknown preset or solver, ``K_n <= 0``, or bad demonstrations.
    """

    def __init__(
        self,
        demonstrations: Sequence[types.Trajectory] | None = None,
        *,
        observation_space: spaces.Box | None = None,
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
        if sample_period is not None and not (math.isfinite(sample_period) and sample_period > 0):
            raise ValueError(f"sample_period must be a finite positive number of seconds, got {sample_period}.")
        self.sample_period = float(sample_period) if sample_period is not None else 1.0
        self.rng = rng if rng is not None else np.random.default_rng()
        self.device = get_device(device)
        self.observation_space = observation_space
        self.action_space = action_space
        self._torch_gen = torch.Generator(device=self.device).manual_seed(int(self.rng.integers(2**31)))
        self._data: WindowDataset | None = None
        self._fitted_statistics = False
        self._policy: RMBILPolicy | None = None
        self.history: list[PhaseResult] = []
        self._logged_epochs = 0
        self._curriculum_horizon: int | None = None  # set by the controller phase's horizon curriculum
        if observation_space is not None and action_space is not None:
            self._build(observation_space, action_space)
        super().__init__(demonstrations=demonstrations, custom_logger=custom_logger or imit_logger.configure(format_strs=[]))

    def __setstate__(self, state: dict[str, Any]) -> None:
        # imitation's __setstate__ attaches a fresh stdout logger to copies; keep copies as quiet as the original.
        super().__setstate__(state)
        self._logger = imit_logger.configure(format_strs=[])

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
        ).to(self.device)
        self.controller = NDIController(n, m, cfg.controller_hidden, cfg.activation).to(self.device)
        self.generator = CVAEGenerator(n, cfg.latent_dim, cfg.generator_hidden, cfg.activation).to(self.device)
        self._policy = RMBILPolicy(
            self.observation_space,
            self.action_space,
            self.controller,
            self.generator,
            self.obs_normalizer,
            self.act_normalizer,
            gain=cfg.gain,
        ).to(self.device)

    def set_demonstrations(self, demonstrations: Sequence[types.Trajectory]) -> None:
        """Validates and stores the demonstrations.

        The normalization statistics (and the controller's and generator's input scales) are estimated from the first
        demonstrations set and then kept, so that trained networks stay valid if the data is later replaced.

        Raises:
            TypeError: For data that is not a sequence of trajectories, or non-Box spaces.
            ValueError: For too-short trajectories, shapes that disagree with the spaces, or NaN/inf values.
        """
        trajs, obs_space, act_space = validate_demonstrations(
            demonstrations, self.config.horizon, self.observation_space, self.action_space
        )
        if self._policy is None:
            self._build(obs_space, act_space)
        if not self._fitted_statistics:
            self._fit_statistics(trajs)
        self._data = WindowDataset.build(trajs, self.config.horizon, self.obs_normalizer, self.act_normalizer, self.device)

    @torch.no_grad()
    def _fit_statistics(self, trajs: Sequence[types.Trajectory]) -> None:
        obs = torch.as_tensor(np.concatenate([np.asarray(t.obs, np.float32) for t in trajs]), device=self.device)
        acts = torch.as_tensor(np.concatenate([np.asarray(t.acts, np.float32) for t in trajs]), device=self.device)
        self.obs_normalizer.fit(obs)
        self.act_normalizer.fit(acts)
        # Spread of one step of the normalized state: the scale of x_r - x for the controller and generator inputs.
        steps = torch.cat(
            [
                torch.diff(self.obs_normalizer(torch.as_tensor(np.asarray(t.obs, np.float32), device=self.device)), dim=0)
                for t in trajs
            ]
        )
        step_std = steps.std(dim=0, unbiased=False).clamp_min(1e-3)
        self.generator.step_scale.copy_(step_std)
        self.controller.nu_scale.copy_(self.config.gain * step_std)
        self._fitted_statistics = True

    @property
    def policy(self) -> RMBILPolicy:
        """The inference policy (an SB3 ``BasePolicy``): CVAE decoder + robust NDI controller."""
        if self._policy is None:
            raise RuntimeError("RMBIL has no networks yet: pass demonstrations (or both spaces) first.")
        return self._policy

    def _require_data(self) -> WindowDataset:
        if self._data is None:
            raise RuntimeError("No demonstrations: call set_demonstrations() or pass them to RMBIL(...) first.")
        return self._data

    def _action_bounds(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        low = torch.as_tensor(self.action_space.low, device=self.device)
        high = torch.as_tensor(self.action_space.high, device=self.device)
        if not (torch.all(torch.isfinite(low)) and torch.all(torch.isfinite(high))):
            return None
        return self.act_normalizer(low), self.act_normalizer(high)

    # ------------------------------------------------------------------ phases
    def _run_phase(
        self,
        phase: str,
        module: nn.Module,
        lr: float,
        n_epochs: int,
        tol: float,
        indices: torch.Tensor,
        loss_fn: Callable[[torch.Tensor], tuple[torch.Tensor, dict[str, float]]],
        diagnostics: Callable[[], dict[str, float]] | None,
        progress_bar: bool,
        on_epoch: Callable[[int], None] | None = None,
        weight_decay: float = 0.0,
    ) -> PhaseResult:
        """The loop shared by all phases: epochs of shuffled batches, lr decay, tolerance stop, divergence guard."""
        cfg = self.config
        start = time.perf_counter()
        if n_epochs <= 0:
            result = PhaseResult(phase, 0, float("nan"), "skipped", 0.0, 0)
            self.history.append(result)
            return result
        params = [p for p in module.parameters() if p.requires_grad]
        optimizer = (
            torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay) if weight_decay else torch.optim.Adam(params, lr=lr)
        )
        scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_decay_every, gamma=cfg.lr_decay)
        good_state = copy.deepcopy(module.state_dict())
        first_loss, last_loss, status, batches, metrics = None, float("nan"), "max_epochs", 0, {}
        bar = tqdm.trange(n_epochs, desc=f"RMBIL {phase}", disable=not progress_bar, leave=False)
        epochs_done = 0
        for epoch in bar:
            if cfg.windows_per_epoch is not None:
                picks = torch.randint(len(indices), (cfg.windows_per_epoch,), generator=self._torch_gen, device=self.device)
            else:
                picks = torch.randperm(len(indices), generator=self._torch_gen, device=self.device)
            if on_epoch is not None:
                on_epoch(epoch)
            total, count, bad = 0.0, 0, None
            for batch in indices[picks].split(cfg.batch_size):
                loss, _ = loss_fn(batch)
                if not torch.isfinite(loss):
                    bad = f"the {phase} loss became {loss.item()} in epoch {epoch}"
                    break
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.max_grad_norm is not None:
                    norm = torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
                    if not torch.isfinite(norm):
                        bad = f"the {phase} gradients became non-finite in epoch {epoch}"
                        break
                optimizer.step()
                total += loss.item() * len(batch)
                count += len(batch)
                batches += 1
            epoch_loss = total / max(count, 1)
            if bad is None and first_loss is not None and epoch_loss > DIVERGENCE_FACTOR * first_loss:
                bad = f"the {phase} loss diverged to {epoch_loss:.3g} (first epoch {first_loss:.3g}) in epoch {epoch}"
            if bad is not None:
                module.load_state_dict(good_state)
                status = "diverged"
                message = (
                    f"RMBIL stopped the {phase} phase: {bad}. The weights of the last good epoch were restored. "
                    f"Try a smaller {phase}_lr, a shorter horizon, or a smaller max_grad_norm."
                )
                warnings.warn(message, RuntimeWarning, stacklevel=3)
                self.logger.log(message)
                break
            first_loss = epoch_loss if first_loss is None else first_loss
            last_loss = epoch_loss
            good_state = copy.deepcopy(module.state_dict())
            epochs_done = epoch + 1
            metrics = {f"rmbil/{phase}_loss": epoch_loss, f"rmbil/{phase}_lr": optimizer.param_groups[0]["lr"]}
            if diagnostics is not None:
                metrics.update(diagnostics())
            for key, value in metrics.items():
                self.logger.record(key, value)
            self.logger.record("rmbil/phase_epoch", epoch)
            self.logger.dump(self._logged_epochs)
            self._logged_epochs += 1
            bar.set_postfix(loss=f"{epoch_loss:.3g}")
            if epoch_loss < tol and self._controller_horizon == cfg.horizon:  # no early stop mid-curriculum
                status = "converged"
                break
            scheduler.step()
        bar.close()
        result = PhaseResult(phase, epochs_done, last_loss, status, time.perf_counter() - start, batches, metrics)
        self.history.append(result)
        return result

    def _tracking_loss(self, batch: torch.Tensor, noise: StateNoiseInjection | None) -> tuple[torch.Tensor, dict]:
        data, cfg = self._require_data(), self.config
        states, actions = data.windows(batch, self._controller_horizon)
        pred, _ = closed_loop_rollout(
            self.dynamics,
            self.controller,
            states[:, 0],
            states[:, 1:],
            cfg.gain,
            self.sample_period,
            noise=noise,
            action_bounds=self._action_bounds(),
        )
        loss = torch.mean((pred - states[:, 1:]) ** 2)
        if cfg.action_consistency > 0:
            implied = self.controller.track(states[:, :-1], states[:, 1:], cfg.gain)
            loss = loss + cfg.action_consistency * torch.mean((implied - actions) ** 2)
        return loss, {}

    @property
    def _controller_horizon(self) -> int:
        return self._curriculum_horizon or self.config.horizon

    def _curriculum(self, epoch: int) -> None:
        """Horizon of the controller phases at ``epoch``: grows from 1 to ``horizon`` over ``horizon_curriculum``."""
        cfg = self.config
        ramp = cfg.horizon_curriculum
        self._curriculum_horizon = cfg.horizon if ramp == 0 else min(cfg.horizon, 1 + (cfg.horizon - 1) * epoch // ramp)

    def train_dynamics(self, n_epochs: int | None = None, progress_bar: bool = True) -> PhaseResult:
        """Phase 1: fits ``f_theta`` to the multi-step state error ``L_theta(tau)`` (Algorithm 1, lines 1-7)."""
        data, cfg = self._require_data(), self.config

        def loss_fn(batch: torch.Tensor) -> tuple[torch.Tensor, dict]:
            states, actions = data.windows(batch, cfg.horizon)
            pred = self.dynamics.rollout(states[:, 0], actions, self.sample_period)
            return torch.mean((pred[:, 1:] - states[:, 1:]) ** 2), {}

        return self._run_phase(
            "dynamics",
            self.dynamics,
            cfg.dynamics_lr,
            cfg.dynamics_epochs if n_epochs is None else n_epochs,
            cfg.dynamics_tol,
            data.starts,
            loss_fn,
            None,
            progress_bar,
            weight_decay=cfg.dynamics_weight_decay,
        )

    def train_controller(self, n_epochs: int | None = None, progress_bar: bool = True) -> PhaseResult:
        """Phase 2: trains ``pi_phi`` in closed loop through the frozen dynamics (Algorithm 1, lines 8-12)."""
        data, cfg = self._require_data(), self.config
        with _Freeze([self.dynamics]):
            try:
                return self._run_phase(
                    "controller",
                    self.controller,
                    cfg.controller_lr,
                    cfg.controller_epochs if n_epochs is None else n_epochs,
                    cfg.controller_tol,
                    data.starts,
                    lambda batch: self._tracking_loss(batch, None),
                    self._controller_diagnostics,
                    progress_bar,
                    self._curriculum,
                )
            finally:
                self._curriculum_horizon = None

    def train_robust(self, n_epochs: int | None = None, progress_bar: bool = True) -> PhaseResult:
        """Phase 3: refines ``pi_phi`` with noise ``sigma_x`` on the internal state (Algorithm 1, lines 13-17).

        With ``sigma_x = 0`` the phase is skipped: that is MBIL.
        """
        data, cfg = self._require_data(), self.config
        n_epochs = cfg.robust_epochs if n_epochs is None else n_epochs
        if cfg.sigma_x == 0:
            n_epochs = 0
        noise = StateNoiseInjection(cfg.sigma_x, cfg.noise_mode, cfg.noise_target, generator=self._torch_gen)
        with _Freeze([self.dynamics]):
            return self._run_phase(
                "robust",
                self.controller,
                cfg.controller_lr,
                n_epochs,
                cfg.robust_tol,
                data.starts,
                lambda batch: self._tracking_loss(batch, noise),
                self._controller_diagnostics,
                progress_bar,
            )

    def train_generator(self, n_epochs: int | None = None, progress_bar: bool = True) -> PhaseResult:
        """Trains the CVAE on consecutive state pairs with the loss of Eq. (20)."""
        data, cfg = self._require_data(), self.config

        def loss_fn(batch: torch.Tensor) -> tuple[torch.Tensor, dict]:
            condition = data.states[batch]
            if cfg.generator_noise > 0:
                condition = condition + cfg.generator_noise * torch.randn(
                    condition.shape, generator=self._torch_gen, device=self.device
                )
            loss, _, _ = self.generator.loss(data.states[batch + 1], condition, cfg.kl_weight)
            return loss, {}

        return self._run_phase(
            "generator",
            self.generator,
            cfg.generator_lr,
            cfg.generator_epochs if n_epochs is None else n_epochs,
            cfg.generator_tol,
            data.pairs,
            loss_fn,
            self._generator_diagnostics,
            progress_bar,
        )

    @torch.no_grad()
    def _diagnostic_batch(self, size: int = 2048) -> torch.Tensor:
        data = self._require_data()
        gen = torch.Generator(device=self.device).manual_seed(12345)
        return data.starts[torch.randint(len(data.starts), (min(size, len(data.starts)),), generator=gen, device=self.device)]

    @torch.no_grad()
    def _controller_diagnostics(self) -> dict[str, float]:
        """Implied action error: the controller's actions on the expert's states against the expert's actions."""
        data, cfg = self._require_data(), self.config
        idx = self._diagnostic_batch()
        states, actions = data.windows(idx, 1)
        implied = self.controller.track(states[:, 0], states[:, 1], cfg.gain)
        return {"rmbil/implied_action_mse": torch.mean((implied - actions[:, 0]) ** 2).item()}

    @torch.no_grad()
    def _generator_diagnostics(self) -> dict[str, float]:
        """Error of the deterministic reference (``z = 0``) against the demonstrated next state."""
        data = self._require_data()
        idx = data.pairs[self._diagnostic_batch() % len(data.pairs)]
        ref = self.generator.reference(data.states[idx], deterministic=True)
        return {"rmbil/reference_mse": torch.mean((ref - data.states[idx + 1]) ** 2).item()}

    def train(
        self,
        *,
        dynamics_epochs: int | None = None,
        controller_epochs: int | None = None,
        robust_epochs: int | None = None,
        generator_epochs: int | None = None,
        progress_bar: bool = True,
    ) -> list[PhaseResult]:
        """Runs Algorithm 1 (dynamics, controller, robust refinement) and fits the generator.

        Args:
            dynamics_epochs: Epoch cap of phase 1; the config's when None.
            controller_epochs: Epoch cap of phase 2; the config's when None.
            robust_epochs: Epoch cap of phase 3; the config's when None.
            generator_epochs: Epoch cap of the CVAE; the config's when None.
            progress_bar: Show one progress bar per phase.

        Returns:
            One :class:`PhaseResult` per phase.
        """
        return [
            self.train_dynamics(dynamics_epochs, progress_bar),
            self.train_controller(controller_epochs, progress_bar),
            self.train_robust(robust_epochs, progress_bar),
            self.train_generator(generator_epochs, progress_bar),
        ]

    def learn(self, progress_bar: bool = True, **epochs: int | None) -> RMBIL:
        """SB3-style alias of :meth:`train` that returns self, so ``RMBIL(demos).learn()`` works."""
        self.train(progress_bar=progress_bar, **epochs)
        return self

    def diagnose(
        self,
        trajectories: Sequence[types.Trajectory],
        env: gym.Env | None = None,
        open_loop_steps: Sequence[int] = (1, 10, 50),
    ) -> dict[str, float]:
        """Measures the fit on held-out demonstrations and records it under ``rmbil/diagnostics/...``.

        Args:
            trajectories: Held-out demonstrations (not the training ones, for an honest figure).
            env: The env they came from; enables the input-sensitivity check (it sets MuJoCo states, and is not
                training interaction).
            open_loop_steps: Steps at which the open-loop state error is reported.

        Returns:
            The measurements: implied action MSE, open-loop MSE per step, and with ``env`` the input-sensitivity
            R^2 and cosine (see :mod:`sb3_rmbil.diagnostics`).
        """
        trajs, _, _ = validate_demonstrations(
            trajectories, max(open_loop_steps) + 1, self.observation_space, self.action_space
        )
        out = {"implied_action_mse": diagnostics.implied_action_error(self, trajs)}
        for step, err in diagnostics.open_loop_error(self, trajs, open_loop_steps).items():
            out[f"open_loop_mse_{step}"] = err
        if env is not None:
            for key, value in diagnostics.input_sensitivity(self, env, trajs).items():
                out[f"input_sensitivity_{key}"] = value
        for key, value in out.items():
            self.logger.record(f"rmbil/diagnostics/{key}", value)
        self.logger.dump(self._logged_epochs)
        return out

    # ------------------------------------------------------------------ save / load
    def save(self, path: str | os.PathLike, overwrite: bool = False) -> str:
        """Saves everything needed to act and to keep training: hyperparameters, spaces, all weights.

        Args:
            path: Destination (``.zip`` is appended when it has no suffix).
            overwrite: Replace an existing file; by default an existing file raises ``FileExistsError``.

        Returns:
            The path written.
        """
        policy = self.policy
        meta = {
            "preset": self.preset,
            "config": self.config.to_dict(),
            "sample_period": self.sample_period,
            "observation_space": box_to_json(self.observation_space),
            "action_space": box_to_json(self.action_space),
            "gain": np.asarray(policy.gain).tolist(),
            "fitted_statistics": self._fitted_statistics,
        }
        state = {
            "obs_normalizer": self.obs_normalizer.state_dict(),
            "act_normalizer": self.act_normalizer.state_dict(),
            "dynamics": self.dynamics.state_dict(),
            "controller": self.controller.state_dict(),
            "generator": self.generator.state_dict(),
        }
        return str(save_archive(path, _FORMAT, meta, state, overwrite))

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
        meta, state = load_archive(path, _FORMAT, device)
        config = dict(meta["config"])
        model = cls(
            observation_space=box_from_json(meta["observation_space"]),
            action_space=box_from_json(meta["action_space"]),
            device=device,
            custom_logger=custom_logger,
            rng=rng,
            preset=meta["preset"],
            sample_period=meta["sample_period"],
            **{k: tuple(v) if isinstance(v, list) else v for k, v in config.items()},
        )
        for name in ("obs_normalizer", "act_normalizer", "dynamics", "controller", "generator"):
            getattr(model, name).load_state_dict(state[name])
        model.policy.gain = meta["gain"]
        model._fitted_statistics = bool(meta.get("fitted_statistics", True))
        if demonstrations is not None:
            model.set_demonstrations(demonstrations)
        return model

    def set_gain(self, gain: float | Sequence[float]) -> None:
        """Sets ``K_n`` of the inference policy (the training gain stays ``config.gain``)."""
        self.policy.gain = gain  # the policy's setter validates it


class _Freeze:
    """Context manager that freezes modules (no gradients to their parameters) and restores them afterwards."""

    def __init__(self, modules: Sequence[nn.Module]) -> None:
        self.modules = modules
        self._saved: list[list[bool]] = []

    def __enter__(self) -> _Freeze:
        self._saved = [[p.requires_grad for p in m.parameters()] for m in self.modules]
        for m in self.modules:
            m.requires_grad_(False)
        return self

    def __exit__(self, *exc: Any) -> None:
        for m, flags in zip(self.modules, self._saved, strict=True):
            for p, flag in zip(m.parameters(), flags, strict=True):
                p.requires_grad_(flag)
