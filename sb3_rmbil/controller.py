"""The NDI tracking controller trained through the frozen Neural ODE (paper Sec. III-B, Eq. (5)-(6), Prop. 3.1).

The controller is a network ``u = pi_phi(nu, x)`` with the virtual input ``nu = K_n (x_r - x)`` of Eq. (5). It is trained
in closed loop (Algorithm 1, phase 2): from an expert state, it picks ``u_k`` to track the next expert state, the frozen
dynamics integrates one ZOH interval, and the state error over the horizon ``tau`` is the loss ``L_phi(tau)``. When
``L_theta`` and ``L_phi`` are small and the dynamics is input-affine, Proposition 3.1 says ``pi_phi`` approximates the
NDI law ``u_ndi = G^-1(x) (nu - a(x))`` of Eq. (6) on the states seen in the demonstrations.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import nn

from sb3_rmbil.dynamics import ActuatedNeuralODE
from sb3_rmbil.networks import mlp
from sb3_rmbil.noise_injection import StateNoiseInjection


class NDIController(nn.Module):
    """The tracking policy ``pi_phi(nu, x)`` on normalized states and actions.

    The virtual input ``nu`` is divided by ``train_gain * step_scale`` before it enters the network: ``step_scale`` is
    the per-dimension spread of one demonstrated step (a buffer, set from the demonstrations), ``train_gain`` the
    ``K_n`` of training (``RMBILConfig.gain``, which is its only source). This is plain input normalization: it keeps
    the network well conditioned for small gains such as the paper's ``K_n = 0.1``, and it is linear, so a larger
    ``K_n`` at inference still means a proportionally larger ``nu``.

    Args:
        state_dim: Size of the state.
        action_dim: Size of the action.
        hidden: Width of each hidden layer (paper: two layers of 320).
        activation: Hidden activation name (paper: ``"elu"``).
        train_gain: ``K_n`` of training.
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (320, 320),
        activation: str = "elu",
        train_gain: float = 0.1,
    ) -> None:
        super().__init__()
        self.net = mlp(2 * state_dim, action_dim, hidden, activation)
        self.train_gain = float(train_gain)
        self.register_buffer("step_scale", torch.ones(state_dim))

    def forward(self, nu: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``pi_phi(nu, x)``: the normalized action."""
        return self.net(torch.cat([nu / (self.train_gain * self.step_scale), x], dim=-1))

    def track(self, x: torch.Tensor, x_ref: torch.Tensor, gain: torch.Tensor | float) -> torch.Tensor:
        """The action that tracks ``x_ref`` from ``x`` with the linear outer loop ``nu = K_n (x_r - x)`` (Eq. (5))."""
        return self(gain * (x_ref - x), x)


def implied_action_mse(
    controller: NDIController, x: torch.Tensor, x_next: torch.Tensor, u: torch.Tensor, gain: torch.Tensor | float
) -> torch.Tensor:
    """Mean squared error of ``pi_phi(K_n (x_{t+1} - x_t), x_t)`` against the expert's ``u_t`` (normalized units).

    On the expert's own states, tracking the expert's next state, Proposition 3.1 says the controller should act as
    the expert did when the model is right. It is the action-consistency term of the loss and a diagnostic of a fit.
    """
    return torch.mean((controller.track(x, x_next, gain) - u) ** 2)


def clamp_actions(u: torch.Tensor, action_bounds: tuple[torch.Tensor, torch.Tensor] | None) -> torch.Tensor:
    """``u`` clamped to normalized ``(low, high)``, as the real actuators clamp it; ``u`` itself without bounds."""
    if action_bounds is None:
        return u
    return torch.maximum(torch.minimum(u, action_bounds[1]), action_bounds[0])


def closed_loop_rollout(
    dynamics: ActuatedNeuralODE,
    controller: NDIController,
    x0: torch.Tensor,
    references: torch.Tensor | Callable[[torch.Tensor], torch.Tensor],
    gain: torch.Tensor | float,
    dt: float,
    noise: StateNoiseInjection | None = None,
    action_bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
    steps: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Closed-loop tracking through the dynamics (Fig. 1-(c)): the prediction behind ``L_phi(tau)`` and ``L'_phi(tau)``.

    At step ``k`` the controller picks ``u_k = pi_phi(K_n (x_r[k+1] - x_k), x_k)`` and the dynamics integrates one ZOH
    interval from ``x_k`` under ``u_k``. With noise injection (Prop. 3.2) the controller sees ``x'_k ~ N(x_k, sigma_x)``
    instead, and the dynamics integrates from ``x'_k`` (target ``"state"``) or from ``x_k`` (target ``"observation"``).
    With target ``"action"`` the controller sees ``x_k`` and the dynamics integrates ``u'_k ~ N(u_k, sigma_x)``, clamped
    to the bounds; the returned actions are the controller's own ``u_k``. With a function as ``references`` the
    reference of step ``k`` is proposed from the state the controller sees, as the deployed policy's generator does.

    Args:
        dynamics: The (frozen) Neural ODE.
        controller: The tracking controller.
        x0: Initial states, ``(batch, state_dim)``.
        references: Reference states ``x_r[1..tau]``, ``(batch, tau, state_dim)``, or a function from the seen states
            ``(batch, state_dim)`` to the next references (then ``steps`` is the horizon).
        gain: The gain ``K_n`` (scalar or per-dimension).
        dt: Sample period.
        noise: Noise injection, or None.
        action_bounds: Normalized ``(low, high)`` to clamp the actions to, as the real actuators would, or None.
        steps: The horizon ``tau`` with a function as ``references``; None with a tensor (its length).

    Returns:
        ``(states, actions)``: predicted states ``x_hat[1..tau]`` of shape ``(batch, tau, state_dim)`` and the actions,
        ``(batch, tau, action_dim)``.

    Raises:
        ValueError: For a function as ``references`` without ``steps``, or a tensor with ``steps``.
    """
    propose = references if callable(references) else None
    if (propose is None) != (steps is None):
        raise ValueError(
            "closed_loop_rollout takes either a tensor of references (its length is the horizon) or a function that "
            "proposes them with steps=<horizon>, not both or neither."
        )
    x = x0
    states, actions = [], []
    on_action = noise is not None and noise.target == "action"
    for k in range(references.shape[1] if propose is None else steps):
        seen = x if noise is None or on_action else noise(x, k)
        if noise is not None and noise.target == "state":
            x = seen
        x_ref = references[:, k] if propose is None else propose(seen)
        u = clamp_actions(controller.track(seen, x_ref, gain), action_bounds)
        x = dynamics.step(x, clamp_actions(noise(u, k), action_bounds) if on_action else u, dt)
        states.append(x)
        actions.append(u)
    return torch.stack(states, dim=1), torch.stack(actions, dim=1)
