"""Robustness by noise injection on the internal ODE state (paper Sec. III-C, Prop. 3.2, appendix A).

During the refinement phase (Algorithm 1, phase 3) the internal state of the closed loop is sampled as
``x'(t) ~ N(x(t), sigma_x)``. The controller then has to bring the perturbed state back onto the expert's trajectory,
and appendix A shows that the extra effort it learns acts as a sliding-mode term ``u_smc = G^-1 K_s sgn(sigma(x))``.
With ``sigma_x = 0`` the refinement is a no-op and RMBIL reduces to MBIL.

Where in the window the noise is drawn is a registered choice (:data:`NOISE_MODES`):

* ``"every_step"``: every internal state of the window is perturbed (the literal reading of Algorithm 1).
* ``"initial"``: only the window's initial state is perturbed; the rest of the window measures the recovery.

What the noise perturbs is a second choice (:data:`NOISE_TARGETS`):

* ``"state"``: the internal ODE state itself, so the perturbation propagates (a disturbance the controller must
  reject, as DART perturbs the expert's trajectory).
* ``"observation"``: only the state the controller sees (``pi_phi`` and ``nu``), while ``f_theta`` integrates from the
  clean state; this is appendix A's Eq. (23), where "the noise is injected outside of the system dynamics".
* ``"action"``: the action that ``f_theta`` integrates, ``u' = u + sigma_x * eps`` in normalized action units (and
  clamped to the actuators' bounds), while the controller sees the clean state: a disturbance that enters where the
  actuators do, so the model itself shapes it (beyond the paper; issue #15 lists action noise among its candidates).
"""

from __future__ import annotations

import torch

from sb3_rmbil.registry import Registry

#: Registry of noise-injection modes: the steps of a window at which the internal state is perturbed.
NOISE_MODES: Registry[str] = Registry(
    "noise mode", {"every_step": "every step of the window", "initial": "the window's first state only"}
)
#: Registry of noise targets: what the perturbation applies to.
NOISE_TARGETS: Registry[str] = Registry(
    "noise target",
    {
        "state": "the model integrates from the perturbed state",
        "observation": "only the controller sees the perturbed state",
        "action": "the model integrates a perturbed action; the controller sees the clean state",
    },
)


class StateNoiseInjection:
    """Gaussian perturbation ``x' = x + sigma_x * eps`` of the normalized internal state (or, with target
    ``"action"``, of the normalized action the model integrates).

    Args:
        sigma_x: Standard deviation in normalized state units (action units for target ``"action"``; scalar or per
            dimension). Must be >= 0.
        mode: One of :data:`NOISE_MODES`.
        target: One of :data:`NOISE_TARGETS`.
        generator: Torch random generator, for reproducibility.

    Raises:
        ValueError: For a negative ``sigma_x`` or an unknown ``mode`` or ``target``.
    """

    def __init__(
        self,
        sigma_x: float | torch.Tensor,
        mode: str = "every_step",
        target: str = "state",
        generator: torch.Generator | None = None,
    ) -> None:
        NOISE_MODES.check(mode)
        NOISE_TARGETS.check(target)
        if torch.any(torch.as_tensor(sigma_x) < 0):
            raise ValueError(f"sigma_x must be >= 0, got {sigma_x}.")
        self.sigma_x, self.mode, self.target, self.generator = sigma_x, mode, target, generator

    def drawn_by(self, generator: torch.Generator) -> StateNoiseInjection:
        """The same injection with its noise drawn from ``generator`` (held-out losses use fixed draws)."""
        return StateNoiseInjection(self.sigma_x, self.mode, self.target, generator)

    def __call__(self, x: torch.Tensor, step: int) -> torch.Tensor:
        """Returns the perturbed state (the perturbed action, for target ``"action"``) for step ``step`` of the window."""
        if self.mode == "initial" and step > 0:
            return x
        eps = torch.randn(x.shape, generator=self.generator, dtype=x.dtype, device=x.device)
        return x + eps * self.sigma_x


def goal_exempt(std: float, state_dim: int, static_dims: int, device: torch.device | str) -> float | torch.Tensor:
    """A noise standard deviation on a normalized state of ``state_dim`` entries: ``std`` itself, or where the last
    ``static_dims`` entries are a goal (``sb3_rmbil.goals``), ``std`` per dimension with 0 on the goal's, since a
    goal is a given context that no disturbance moves."""
    if not static_dims:
        return std
    per_dim = torch.full((state_dim,), std, device=device)
    per_dim[-static_dims:] = 0.0
    return per_dim
