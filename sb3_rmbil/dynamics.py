"""Multi-step actuated dynamics with Neural ODE (paper Sec. III-A, Eq. (4), Fig. 2 and appendix D).

The model is a continuous vector field ``dx/dt = f_theta(x, u)`` on normalized states and actions. The control input is
held by a zero-order hold (ZOH): ``u(t) = u_i`` on ``[t_i, t_{i+1})``. Each ZOH interval is integrated by its own solver
call, so no solver step ever straddles the jump of ``u`` at a sample time, for fixed-grid and adaptive solvers alike.
The training loss is the multi-step state error ``L_theta(tau) = ||x_e[i:i+tau] - x_hat[i:i+tau]||^2`` over windows of
the demonstrations (Algorithm 1, phase 1).

Two structures are registered in :data:`DYNAMICS_STRUCTURES`:

* ``"mlp"``: ``f_theta(x, u)`` is one MLP on ``[x, u]``, as in the paper.
* ``"input_affine"``: ``f_theta(x, u) = a_theta(x) + G_theta(x) u``, the structure Proposition 3.1 assumes.

Beyond the paper, ``members > 1`` makes ``f_theta`` several fields of one structure, each from its own initial
weights (:class:`_FieldEnsemble`): row ``i`` of a batch is integrated by member ``i % members``, so one batch of the
controller phases is rolled out through several worlds that agree on the demonstrations and differ off them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torchdiffeq
from torch import nn
from torchdiffeq._impl.odeint import SOLVERS as _TORCHDIFFEQ_SOLVERS  # the method classes (torchdiffeq==0.2.5 pinned)

from sb3_rmbil.networks import mlp
from sb3_rmbil.registry import Registry


@dataclass(frozen=True)
class SolverSpec:
    """How a torchdiffeq method is driven over one ZOH interval.

    Attributes:
        adaptive: Whether the method chooses its own step (then ``rtol``/``atol`` apply, ``substeps`` does not).
        one_step: Whether a step reads nothing but its own start (no history, as the Adams methods keep): such a
            method's step function is called directly (:meth:`ActuatedNeuralODE.step`), without ``odeint``.
    """

    adaptive: bool
    one_step: bool = False


#: Registry of ODE solvers by torchdiffeq method name. torchdiffeq 0.2.5 has no ``"adams"`` (the paper's adaptive
#: Adams method): ``"dopri5"`` is the adaptive stand-in of the ``"paper"`` preset.
SOLVERS: Registry[SolverSpec] = Registry(
    "ODE solver",
    {
        "euler": SolverSpec(adaptive=False, one_step=True),
        "midpoint": SolverSpec(adaptive=False, one_step=True),
        "heun3": SolverSpec(adaptive=False, one_step=True),
        "rk4": SolverSpec(adaptive=False, one_step=True),
        "explicit_adams": SolverSpec(adaptive=False),
        "implicit_adams": SolverSpec(adaptive=False),
        "dopri5": SolverSpec(adaptive=True),
        "dopri8": SolverSpec(adaptive=True),
        "bosh3": SolverSpec(adaptive=True),
        "fehlberg2": SolverSpec(adaptive=True),
        "adaptive_heun": SolverSpec(adaptive=True),
    },
    hints={"adams": "torchdiffeq 0.2.5 has no 'adams': use 'dopri5' (adaptive) or 'explicit_adams' (fixed grid)."},
)


def get_solver(name: str) -> SolverSpec:
    """Returns the :class:`SolverSpec` registered as ``name``.

    Raises:
        ValueError: If ``name`` is not a registered solver.
    """
    return SOLVERS.get(name)


class _MLPField(nn.Module):
    """``f_theta(x, u)`` as one MLP on the concatenated state and input."""

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int], activation: str) -> None:
        super().__init__()
        self.net = mlp(state_dim + action_dim, state_dim, hidden, activation, last_layer_gain=0.1)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([x, u], dim=-1))


class _InputAffineField(nn.Module):
    """``f_theta(x, u) = a_theta(x) + G_theta(x) u`` (Eq. (1), the structure of Proposition 3.1)."""

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int], activation: str) -> None:
        super().__init__()
        self.state_dim, self.action_dim = state_dim, action_dim
        self.drift = mlp(state_dim, state_dim, hidden, activation, last_layer_gain=0.1)
        self.gain = mlp(state_dim, state_dim * action_dim, hidden, activation, last_layer_gain=0.1)

    def input_matrix(self, x: torch.Tensor) -> torch.Tensor:
        """``G_theta(x)``, of shape ``(..., state_dim, action_dim)``."""
        return self.gain(x).reshape(*x.shape[:-1], self.state_dim, self.action_dim)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.drift(x) + (self.input_matrix(x) @ u.unsqueeze(-1)).squeeze(-1)


#: Registry of vector-field structures.
DYNAMICS_STRUCTURES: Registry[type[nn.Module]] = Registry(
    "dynamics structure", {"mlp": _MLPField, "input_affine": _InputAffineField}
)


class _FieldEnsemble(nn.Module):
    """Several vector fields of one structure; row ``i`` of a batch is integrated by member ``i % len(members)``.

    Rows are split by member, so a batch costs one field's evaluation, not one per member.
    """

    def __init__(self, members: Sequence[nn.Module]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        n = len(self.members)
        out = x.new_empty(x.shape)
        for k, field in enumerate(self.members):
            out[k::n] = field(x[k::n], u[k::n])
        return out


class _StaticContext(nn.Module):
    """``f_theta`` on a state whose last ``n_static`` dimensions are a context that does not move (a goal): they are
    not inputs of the field, and their derivative is zero."""

    def __init__(self, field: nn.Module, state_dim: int, n_static: int) -> None:
        super().__init__()
        self.field = field
        mask = torch.ones(state_dim)
        mask[state_dim - n_static :] = 0.0
        self.register_buffer("mask", mask)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.mask * self.field(self.mask * x, u)


class _ZOHField(nn.Module):
    """The vector field seen by the solver over one ZOH interval, with the held input and the output scale as
    attributes (set by :meth:`ActuatedNeuralODE.step`).

    It is a module (not a closure) so that ``torchdiffeq.odeint_adjoint`` can find the parameters of ``f_theta``.
    """

    def __init__(self, field: nn.Module) -> None:
        super().__init__()
        self.field = field
        self.u: torch.Tensor | None = None
        self.scale: torch.Tensor | None = None

    def forward(self, t: torch.Tensor, y: torch.Tensor, perturb: object = None) -> torch.Tensor:
        del t, perturb  # the input is constant over the interval: the field is autonomous there
        return self.scale * self.field(y, self.u)


class _ZOHAugmentedField(nn.Module):
    """The same field on the augmented state ``[x, u]`` with ``du/dt = 0``, for the adjoint method.

    The adjoint method only back-propagates into the initial state and the module's parameters; carrying ``u`` in the
    state lets gradients reach the controller that produced it.
    """

    def __init__(self, field: nn.Module, state_dim: int) -> None:
        super().__init__()
        self.field = field
        self.state_dim = state_dim
        self.scale: torch.Tensor | None = None

    def forward(self, t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        del t
        x, u = y[..., : self.state_dim], y[..., self.state_dim :]
        return torch.cat([self.scale * self.field(x, u), torch.zeros_like(u)], dim=-1)


class ActuatedNeuralODE(nn.Module):
    """Actuated Neural ODE ``dx/dt = f_theta(x, u)`` with a zero-order hold on ``u``.

    States and inputs are in normalized units (see :class:`~sb3_rmbil.normalization.Normalizer`). The model's own
    clock counts ``time_scale`` time units as one: ``step(x, u, dt)`` integrates ``output_scale * f_theta`` over
    ``dt / time_scale``. With ``time_scale`` = the sample period and ``output_scale`` = the spread of one demonstrated
    step (``RMBILConfig.time_unit="sample"``), one interval is 1 whatever unit the sample period is given in, and
    ``f_theta``'s targets are of order 1; with both at 1 (``"period"``) ``f_theta`` is the derivative in the caller's
    time unit.

    Args:
        state_dim: Size of the state ``x``.
        action_dim: Size of the input ``u``.
        hidden: Width of each hidden layer of ``f_theta`` (paper: two layers of 800).
        activation: Hidden activation name (paper: ``"elu"``).
        structure: ``"mlp"`` or ``"input_affine"``, see :data:`DYNAMICS_STRUCTURES`.
        solver: torchdiffeq method name, see :data:`SOLVERS`.
        rtol: Relative tolerance of adaptive solvers.
        atol: Absolute tolerance of adaptive solvers.
        substeps: Fixed-grid steps per ZOH interval (ignored by adaptive solvers).
        adjoint: Back-propagate with the adjoint method (``torchdiffeq.odeint_adjoint``), trading compute for memory.
        time_scale: Time units per unit of the model's clock (see above).
        static_dims: The last ``static_dims`` state dimensions are a context that does not move (the goal of a
            goal-conditioned task, :mod:`sb3_rmbil.goal_tasks`): ``f_theta`` neither reads them nor changes them.
        members: Number of vector fields, each from its own initial weights; row ``i`` of a batch is integrated by
            member ``i % members`` (:meth:`tile` gives every member every row). 1 (the paper) is one field.

    Raises:
        ValueError: For an unknown solver or structure, ``substeps < 1``, ``time_scale <= 0``, ``members < 1`` or
            ``static_dims`` outside ``[0, state_dim)``.
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (256, 256),
        activation: str = "elu",
        structure: str = "mlp",
        solver: str = "rk4",
        rtol: float = 1e-4,
        atol: float = 1e-4,
        substeps: int = 1,
        adjoint: bool = False,
        time_scale: float = 1.0,
        static_dims: int = 0,
        members: int = 1,
    ) -> None:
        super().__init__()
        if members < 1:
            raise ValueError(f"members must be >= 1, got {members}.")
        if not 0 <= static_dims < state_dim:
            raise ValueError(f"static_dims must be in [0, {state_dim}), got {static_dims}.")
        self.solver_spec = get_solver(solver)
        field_class = DYNAMICS_STRUCTURES.get(structure)
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}.")
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}.")
        self.time_scale = float(time_scale)
        #: Per-dimension scale of ``f_theta``'s output (a buffer, set from the demonstrations with ``"sample"``).
        self.register_buffer("output_scale", torch.ones(state_dim))
        self.state_dim, self.action_dim = state_dim, action_dim
        self.solver, self.rtol, self.atol, self.substeps, self.adjoint = solver, rtol, atol, substeps, adjoint
        self.members = int(members)
        fields = [field_class(state_dim, action_dim, hidden, activation) for _ in range(self.members)]
        self.field = fields[0] if self.members == 1 else _FieldEnsemble(fields)
        self.static_dims = int(static_dims)
        if static_dims:
            self.field = _StaticContext(self.field, state_dim, static_dims)
        self._zoh = _ZOHField(self.field)
        self._zoh_aug = _ZOHAugmentedField(self.field, state_dim)
        # The step function of torchdiffeq's own solver, called substep by substep: odeint around every interval (its
        # input checks, time-grid asserts and solution buffer) cost 1-8 % of a training step at the default's sizes,
        # and its asserts are a host sync per step on a GPU (benchmarks/results/speed/probes).
        self._one_step = None
        if self.solver_spec.one_step:
            self._one_step = _TORCHDIFFEQ_SOLVERS[solver](func=None, y0=torch.zeros(()), rtol=rtol, atol=atol)._step_func

    def tile(self, rows: torch.Tensor) -> torch.Tensor:
        """``rows`` repeated once per member along the batch dimension, so that every member integrates every row
        (the Neural ODE's own training); ``rows`` itself with one member."""
        return rows if self.members == 1 else rows.repeat_interleave(self.members, dim=0)

    def derivative(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The time derivative of the normalized state, per unit of the caller's time."""
        return self.output_scale * self.field(x, u) / self.time_scale

    def step(self, x: torch.Tensor, u: torch.Tensor, dt: float) -> torch.Tensor:
        """Integrates one ZOH interval of length ``dt`` from ``x`` with ``u`` held constant.

        Args:
            x: States, shape ``(batch, state_dim)``.
            u: Inputs held over the interval, shape ``(batch, action_dim)``.
            dt: Length of the interval (the sample period).

        Returns:
            The states at the end of the interval, shape ``(batch, state_dim)``.
        """
        n_points = 2 if self.solver_spec.adaptive else self.substeps + 1
        t = torch.linspace(0.0, dt / self.time_scale, n_points, dtype=x.dtype, device=x.device)
        kwargs = {"method": self.solver, "rtol": self.rtol, "atol": self.atol}
        # The scale stays set: the adjoint's backward pass evaluates the field after odeint_adjoint has returned.
        self._zoh.scale = self._zoh_aug.scale = self.output_scale
        if self.adjoint:
            y = torchdiffeq.odeint_adjoint(
                self._zoh_aug, torch.cat([x, u], dim=-1), t, adjoint_params=tuple(self.field.parameters()), **kwargs
            )
            return y[-1, ..., : self.state_dim]
        self._zoh.u = u
        try:
            if self._one_step is None:
                return torchdiffeq.odeint(self._zoh, x, t, **kwargs)[-1]
            # What torchdiffeq's FixedGridODESolver.integrate does on the grid t, without odeint's overhead.
            for t0, t1 in zip(t[:-1], t[1:], strict=True):
                dx, _ = self._one_step(self._zoh, t0, t1 - t0, t1, x)
                x = x + dx
            return x
        finally:
            self._zoh.u = None

    def rollout(self, x0: torch.Tensor, actions: torch.Tensor, dt: float) -> torch.Tensor:
        """Open-loop prediction (Eq. (4)) from ``x0`` under a ZOH input sequence.

        Args:
            x0: Initial states, shape ``(batch, state_dim)``.
            actions: Inputs, shape ``(batch, horizon, action_dim)``; ``actions[:, i]`` is held on interval ``i``.
            dt: Sample period.

        Returns:
            Predicted states ``x_hat[0..horizon]``, shape ``(batch, horizon + 1, state_dim)``, with ``x_hat[0] = x0``.
        """
        states = [x0]
        for i in range(actions.shape[1]):
            states.append(self.step(states[-1], actions[:, i], dt))
        return torch.stack(states, dim=1)
