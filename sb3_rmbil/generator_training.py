"""Training the reference generator (a mixin of the trainer, as :mod:`sb3_rmbil.model_file` is): the CVAE's phase
with the loss of Eq. (20) and, beyond the paper, its options (noise on the condition, the policy's actions in the loss),
and the closed-loop refinement of the generator through the frozen Neural ODE and controller.

Why the refinement: the CVAE learns the next demonstrated state of the states it saw. Off the demonstrations its
reference need not lead back to them. On the deterministic swing-up of ``Pendulum-v1`` the Neural ODE and the
controller were right near upright (the controller tracking the expert's true next states scored the expert's
return), but the CVAE's references there held the pendulum with about a third of the expert's feedback, too little to
hold the top (``docs/results.md``, "The reference near upright").
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from sb3_rmbil.controller import clamp_actions, closed_loop_rollout
from sb3_rmbil.noise_injection import StateNoiseInjection, goal_exempt
from sb3_rmbil.training import Phase, PhaseResult, frozen, heldout_loss


class GeneratorTrainingMixin:
    """``train_generator`` and ``train_generator_closed_loop`` of :class:`~sb3_rmbil.rmbil.RMBIL`."""

    def train_generator(self, n_epochs: int | None = None, progress_bar: bool = True) -> PhaseResult:
        """Trains the generator on consecutive state pairs: the CVAE with the loss of Eq. (20), or the reachable
        generator (``generator_kind="reachable"``) on the next states through the frozen Neural ODE and the
        demonstrated actions; with ``generator_members > 1`` every member on the same batches, each with its own loss
        (:meth:`~sb3_rmbil.generator.CVAEEnsemble.loss`)."""
        data, cfg = self._require_data(), self.config

        def reference_error(batch: torch.Tensor, _: torch.Generator) -> torch.Tensor:
            ref = self.generator.reference(self._val.states[batch], deterministic=True)
            return torch.mean((ref - self._val.states[batch + 1]) ** 2)

        phase = Phase(
            "generator",
            self.generator,
            cfg.generator_lr,
            cfg.generator_epochs if n_epochs is None else n_epochs,
            cfg.generator_tol,
            data.pairs,
            self._generator_loss_fn(),
            diagnostics=self._generator_diagnostics,
            weight_decay=cfg.generator_weight_decay,
            validation=heldout_loss(self._val and self._val.pairs, reference_error, cfg.batch_size),
        )
        with frozen([self.controller, self.dynamics]):  # the reachable generator steps the model
            return self._run(phase, progress_bar)

    def _generator_loss_fn(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """The generator's loss of a batch of training pairs: its own (Eq. (20) for the CVAE), on a condition
        perturbed by ``generator_noise``, plus the ``generator_action_consistency`` term; what does not change
        between batches (the noise scale, the action bounds) is computed once, here."""
        data, cfg = self._require_data(), self.config
        noise_scale = goal_exempt(cfg.generator_noise, self.observation_space.shape[0], self.dynamics.static_dims, self.device)
        bounds = self.normalized_action_bounds()

        def loss_fn(batch: torch.Tensor) -> torch.Tensor:
            condition = data.states[batch]
            if cfg.generator_noise > 0:
                noise = torch.randn(condition.shape, generator=self._torch_gen, device=self.device)
                condition = condition + noise_scale * noise
            loss, _, _ = self.generator.loss(data.states[batch + 1], condition, cfg.kl_weight, data.actions[batch])
            if cfg.generator_action_consistency > 0:
                loss = loss + cfg.generator_action_consistency * self._policy_action_mse(batch, bounds)
            return loss

        return loss_fn

    def train_generator_closed_loop(self, n_epochs: int | None = None, progress_bar: bool = True) -> PhaseResult:
        """Refines the trained generator in closed loop (beyond the paper; ``generator_closed_loop_epochs``, 0 skips
        it): the deployed policy is rolled out ``controller_horizon`` steps through the frozen Neural ODE and
        controller from demonstrated states perturbed by ``generator_closed_loop_sigma``, and its state error to the
        demonstrated window is added to the generator's own loss. The references learn to lead back onto the
        demonstrations, where the CVAE alone proposes only the next demonstrated step of the states it saw."""
        self._require_data()
        cfg, windows = self.config, self._ctrl_data
        n_epochs = cfg.generator_closed_loop_epochs if n_epochs is None else n_epochs
        sigma = goal_exempt(
            cfg.generator_closed_loop_sigma, self.observation_space.shape[0], self.dynamics.static_dims, self.device
        )
        start_noise = StateNoiseInjection(sigma, "initial", "state", generator=self._torch_gen)
        bounds, generator_loss = self.normalized_action_bounds(), self._generator_loss_fn()

        def loss_fn(batch: torch.Tensor) -> torch.Tensor:
            states, _ = windows.windows(batch, cfg.controller_tau)
            pred, _ = closed_loop_rollout(
                self.dynamics,
                self.controller,
                states[:, 0],
                self.generator.reference,  # deterministic (z = 0) by default, as the policy tracks it
                cfg.gain,
                self.sample_period,
                noise=start_noise,
                action_bounds=bounds,
                steps=cfg.controller_tau,
            )
            return torch.mean((pred - states[:, 1:]) ** 2) + generator_loss(batch)  # a window start is a pair

        phase = Phase(
            "generator_closed_loop",
            self.generator,
            cfg.generator_closed_loop_lr,
            n_epochs,
            0.0,
            windows.starts,
            loss_fn,
            diagnostics=self._generator_diagnostics,
            weight_decay=cfg.generator_weight_decay,
        )
        with frozen([self.controller, self.dynamics]):
            return self._run(phase, progress_bar)

    def _policy_action_mse(self, batch: torch.Tensor, bounds: tuple[torch.Tensor, torch.Tensor] | None) -> torch.Tensor:
        """Mean squared error (normalized units) of the deployed policy's actions on the expert's states ``batch``
        against the expert's: the controller at its training gain tracking the deterministic reference, clamped to
        the normalized actuator ``bounds`` (:meth:`normalized_action_bounds`) as the policy is
        (``generator_action_consistency``)."""
        data = self._require_data()
        x = data.states[batch]
        u = self.controller.track(x, self.generator.reference(x, deterministic=True), self.config.gain)
        return torch.mean((clamp_actions(u, bounds) - data.actions[batch]) ** 2)

    @torch.no_grad()
    def _generator_diagnostics(self) -> dict[str, float]:
        """Error of the deterministic reference (``z = 0``) against the demonstrated next state."""
        data = self._require_data()
        idx = data.pairs[self._diagnostic_batch() % len(data.pairs)]
        ref = self.generator.reference(data.states[idx], deterministic=True)
        return {"rmbil/reference_mse": torch.mean((ref - data.states[idx + 1]) ** 2).item()}
