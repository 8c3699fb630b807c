"""Actuated Neural ODE: zero-order hold, solver registry, multi-step accuracy (test (a) of the core issue)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from sb3_rmbil.dynamics import SOLVERS, ActuatedNeuralODE, get_solver
from tests import input_affine


class _Recorder(nn.Module):
    """Vector field ``dx/dt = -x + u`` that records every input it is evaluated with."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[torch.Tensor] = []

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        self.seen.append(u.detach().clone())
        return -x + u


def _with_field(model: ActuatedNeuralODE, field: nn.Module) -> ActuatedNeuralODE:
    model.field = field
    model._zoh.field = field
    model._zoh_aug.field = field
    return model


@pytest.mark.parametrize("solver,substeps", [("rk4", 1), ("rk4", 3), ("euler", 2), ("dopri5", 1), ("bosh3", 1)])
def test_zoh_field_sees_exactly_u_i_inside_interval_i(solver: str, substeps: int) -> None:
    model = _with_field(ActuatedNeuralODE(1, 1, hidden=(4,), solver=solver, substeps=substeps), _Recorder())
    actions = torch.tensor([[[1.0], [-2.0], [3.0], [0.5]]])
    model.rollout(torch.zeros(1, 1), actions, dt=0.3)
    seen = torch.cat(model.field.seen).flatten().tolist()
    # The evaluations form one contiguous block per interval, in order, each holding only that interval's u.
    blocks = [v for i, v in enumerate(seen) if i == 0 or v != seen[i - 1]]
    assert blocks == actions.flatten().tolist()
    if not get_solver(solver).adaptive:
        stages = {"rk4": 4, "euler": 1}[solver]
        assert len(seen) == 4 * substeps * stages


@pytest.mark.parametrize("solver", [name for name in SOLVERS if get_solver(name).one_step])
@pytest.mark.parametrize("substeps", [1, 3])
def test_one_step_solvers_give_exactly_what_odeint_gives(solver: str, substeps: int) -> None:
    # step() calls the method's torchdiffeq step function directly; odeint on the same grid must agree to the bit,
    # values and gradients.
    torch.manual_seed(0)
    model = ActuatedNeuralODE(5, 2, hidden=(16, 16), solver=solver, substeps=substeps, time_scale=0.008)
    assert model._one_step is not None
    model.output_scale.uniform_(0.5, 2.0)
    x, u = torch.randn(7, 5, requires_grad=True), torch.randn(7, 2)
    fast = model.step(x, u, 0.008)
    (fast_grad,) = torch.autograd.grad(fast.square().sum(), x)
    model._one_step = None  # the odeint path
    slow = model.step(x, u, 0.008)
    (slow_grad,) = torch.autograd.grad(slow.square().sum(), x)
    assert torch.equal(fast, slow) and torch.equal(fast_grad, slow_grad)


@pytest.mark.parametrize("solver", ["rk4", "dopri5"])
def test_zoh_rollout_matches_exact_solution(solver: str) -> None:
    # dx/dt = -x + u with u held: x_{k+1} = e^{-dt} x_k + (1 - e^{-dt}) u_k exactly.
    model = _with_field(ActuatedNeuralODE(1, 1, hidden=(4,), solver=solver, rtol=1e-7, atol=1e-7), _Recorder())
    dt, us = 0.4, [1.0, -2.0, 3.0, 0.5, 0.0]
    pred = model.rollout(torch.zeros(1, 1, dtype=torch.float64), torch.tensor([[[u] for u in us]], dtype=torch.float64), dt)
    x, exact = 0.0, [0.0]
    for u in us:
        x = math.exp(-dt) * x + (1 - math.exp(-dt)) * u
        exact.append(x)
    tol = 1e-3 if solver == "rk4" else 1e-6
    np.testing.assert_allclose(pred.flatten().numpy(), exact, atol=tol)


def test_adjoint_gradients_match_direct() -> None:
    torch.manual_seed(0)
    direct = ActuatedNeuralODE(3, 2, hidden=(16,), solver="rk4")
    adjoint = ActuatedNeuralODE(3, 2, hidden=(16,), solver="rk4", adjoint=True)
    adjoint.load_state_dict(direct.state_dict())
    x0 = torch.randn(5, 3)
    grads = []
    for model in (direct, adjoint):
        u = torch.randn(5, 4, 2, generator=torch.Generator().manual_seed(1), requires_grad=True)
        model.rollout(x0, u, 0.1).pow(2).sum().backward()
        grads.append((u.grad.clone(), next(model.parameters()).grad.clone()))
    torch.testing.assert_close(grads[0][0], grads[1][0], rtol=1e-3, atol=1e-5)
    torch.testing.assert_close(grads[0][1], grads[1][1], rtol=1e-3, atol=1e-5)


def test_input_affine_structure_is_affine_in_u() -> None:
    model = ActuatedNeuralODE(3, 2, hidden=(16,), structure="input_affine")
    x, u1, u2 = torch.randn(4, 3), torch.randn(4, 2), torch.randn(4, 2)
    f = model.derivative
    torch.testing.assert_close(f(x, u1 + u2) - f(x, u2), f(x, u1) - f(x, torch.zeros_like(u1)))


@pytest.mark.parametrize("structure", ["mlp", "input_affine"])
def test_members_integrate_row_i_with_member_i_mod_n_and_tile_gives_each_member_every_row(structure: str) -> None:
    torch.manual_seed(0)
    model = ActuatedNeuralODE(3, 2, hidden=(16,), structure=structure, members=3)
    members = list(model.field.members)
    x, u = torch.randn(7, 3), torch.randn(7, 2)
    out = model.field(x, u)
    for i in range(7):
        torch.testing.assert_close(out[i], members[i % 3](x[i : i + 1], u[i : i + 1])[0])
    assert not torch.allclose(members[0](x, u), members[1](x, u))  # each from its own initial weights
    x0, acts = torch.randn(2, 3), torch.randn(2, 4, 2)
    tiled = model.rollout(model.tile(x0), model.tile(acts), 0.1).reshape(2, 3, 5, 3)  # (row, member, time, state)
    for k, field in enumerate(members):
        alone = _with_field(ActuatedNeuralODE(3, 2, hidden=(16,), structure=structure), field)
        torch.testing.assert_close(tiled[:, k], alone.rollout(x0, acts, 0.1))
    torch.testing.assert_close(model.tile(x0), torch.repeat_interleave(x0, 3, dim=0))
    one = ActuatedNeuralODE(3, 2, hidden=(16,))
    assert one.tile(x0) is x0 and not hasattr(one.field, "members")
    with pytest.raises(ValueError, match="members must be >= 1"):
        ActuatedNeuralODE(3, 2, members=0)


def test_members_share_gradients_only_with_their_own_rows() -> None:
    torch.manual_seed(0)
    model = ActuatedNeuralODE(3, 2, hidden=(16,), members=2)
    x, u = torch.randn(4, 3), torch.randn(4, 2)
    model.field(x, u)[0::2].sum().backward()  # rows 0 and 2: member 0's
    first, second = model.field.members
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in first.parameters())
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in second.parameters())


def test_unknown_solver_and_structure_raise() -> None:
    with pytest.raises(ValueError, match="valid names") as err:
        ActuatedNeuralODE(2, 1, solver="adams")
    assert "dopri5" in str(err.value) and "no 'adams'" in str(err.value)
    with pytest.raises(ValueError, match="structure"):
        ActuatedNeuralODE(2, 1, structure="lstm")
    assert {"rk4", "dopri5", "euler"} <= set(SOLVERS)


def test_learned_dynamics_open_loop_error_over_50_steps_is_small(affine_mbil) -> None:
    """(a): from a held-out initial state, under the demonstrated inputs, 50 steps stay close to the truth."""
    model = affine_mbil
    errors = []
    for traj in input_affine.demonstrations(n_episodes=4, seed=99):
        with torch.no_grad():
            x0 = model.obs_normalizer(torch.as_tensor(traj.obs[:1]))
            u = model.act_normalizer(torch.as_tensor(traj.acts[None, :50]))
            pred = model.dynamics.rollout(x0, u, model.sample_period)
            true = model.obs_normalizer(torch.as_tensor(traj.obs[None, :51]))
        errors.append(torch.mean((pred[0, -1] - true[0, -1]) ** 2).item())
    # Normalized units: the state variance is 1, so 0.01 is 1% of it after 50 steps (measured: about 7e-4).
    assert np.mean(errors) < 0.01


def test_time_scale_makes_the_interval_unit_free_and_derivative_is_per_caller_time() -> None:
    torch.manual_seed(0)
    seconds = ActuatedNeuralODE(3, 2, hidden=(16,), solver="euler", time_scale=0.008)
    samples = ActuatedNeuralODE(3, 2, hidden=(16,), solver="euler", time_scale=1.0)
    samples.load_state_dict(seconds.state_dict())
    for model in (seconds, samples):
        model.output_scale.copy_(torch.tensor([0.5, 2.0, 1.0]))
    x, u = torch.randn(4, 3), torch.randn(4, 2)
    step_s, step_1 = seconds.step(x, u, 0.008), samples.step(x, u, 1.0)
    assert torch.equal(step_s, step_1)  # one interval is one interval, whatever the unit
    with torch.no_grad():
        expected = x + 0.008 * seconds.derivative(x, u)  # Euler: one step of the derivative per second
    torch.testing.assert_close(step_s, expected)
    torch.testing.assert_close(seconds.derivative(x, u) * 0.008, samples.derivative(x, u))
    with pytest.raises(ValueError, match="time_scale must be > 0"):
        ActuatedNeuralODE(3, 2, time_scale=0.0)
