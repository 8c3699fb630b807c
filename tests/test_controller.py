"""NDI controller: closed-loop tracking and Proposition 3.1 (test (b) of the core issue)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb3_rmbil.controller import NDIController, closed_loop_rollout
from sb3_rmbil.dynamics import ActuatedNeuralODE
from sb3_rmbil.noise_injection import StateNoiseInjection
from tests import input_affine


def _r2(pred: np.ndarray, target: np.ndarray) -> float:
    return float(1 - np.sum((pred - target) ** 2) / np.sum((target - target.mean(0)) ** 2))


def test_controller_approximates_the_ndi_law_on_demonstration_states(affine_mbil) -> None:
    """(b): pi_phi(K_n (x_r - x), x) ~= G^-1(x) (x_dot_r - a(x)) with the true a and G (Prop. 3.1)."""
    model = affine_mbil
    trajs = input_affine.demonstrations(n_episodes=4, seed=7)
    x = np.concatenate([t.obs[:-1] for t in trajs]).astype(np.float64)
    x_next = np.concatenate([t.obs[1:] for t in trajs]).astype(np.float64)
    u_ndi = input_affine.ndi_action(x, (x_next - x) / input_affine.DT)
    with torch.no_grad():
        xn = model.obs_normalizer(torch.as_tensor(x, dtype=torch.float32))
        rn = model.obs_normalizer(torch.as_tensor(x_next, dtype=torch.float32))
        u = model.act_normalizer.inverse(model.controller.track(xn, rn, model.config.gain)).numpy()
    assert _r2(u, u_ndi) > 0.95  # measured: 0.99


def test_closed_loop_rollout_shapes_bounds_and_noise_targets() -> None:
    torch.manual_seed(0)
    dyn, ctrl = ActuatedNeuralODE(3, 2, hidden=(8,)), NDIController(3, 2, hidden=(8,))
    x0, refs = torch.randn(4, 3), torch.randn(4, 5, 3)
    bounds = (torch.full((2,), -0.1), torch.full((2,), 0.1))
    states, actions = closed_loop_rollout(dyn, ctrl, x0, refs, 0.5, 0.1, action_bounds=bounds)
    assert states.shape == (4, 5, 3) and actions.shape == (4, 5, 2)
    assert actions.abs().max() <= 0.1 + 1e-7
    # Observation noise leaves the integrated state's first step as it would be for the same action.
    clean_states, clean_actions = closed_loop_rollout(dyn, ctrl, x0, refs, 0.5, 0.1)
    noise = StateNoiseInjection(1.0, "initial", "observation", generator=torch.Generator().manual_seed(0))
    noisy_states, noisy_actions = closed_loop_rollout(dyn, ctrl, x0, refs, 0.5, 0.1, noise=noise)
    assert not torch.allclose(noisy_actions[:, 0], clean_actions[:, 0])  # the controller saw the perturbed state
    torch.testing.assert_close(noisy_states[:, 0], dyn.step(x0, noisy_actions[:, 0], 0.1))
    noise = StateNoiseInjection(1.0, "initial", "state", generator=torch.Generator().manual_seed(0))
    moved_states, moved_actions = closed_loop_rollout(dyn, ctrl, x0, refs, 0.5, 0.1, noise=noise)
    assert not torch.allclose(moved_states[:, 0], dyn.step(x0, moved_actions[:, 0], 0.1))
    # Action noise: the controller acts on the clean state, and the model integrates the perturbed, clamped action.
    gen = torch.Generator().manual_seed(0)
    noise = StateNoiseInjection(1.0, "initial", "action", generator=gen)
    pushed_states, pushed_actions = closed_loop_rollout(dyn, ctrl, x0, refs, 0.5, 0.1, noise=noise, action_bounds=bounds)
    torch.testing.assert_close(pushed_actions[:, 0], actions[:, 0])
    applied = torch.clamp(actions[:, 0] + torch.randn(actions[:, 0].shape, generator=gen.manual_seed(0)), -0.1, 0.1)
    assert not torch.allclose(applied, actions[:, 0])
    torch.testing.assert_close(pushed_states[:, 0], dyn.step(x0, applied, 0.1))


def test_closed_loop_rollout_proposes_references_from_the_seen_state_with_a_function() -> None:
    torch.manual_seed(0)
    dyn, ctrl = ActuatedNeuralODE(3, 2, hidden=(8,)), NDIController(3, 2, hidden=(8,))
    x0, refs = torch.randn(4, 3), torch.randn(4, 5, 3)
    queue = list(refs.unbind(1))
    expected = closed_loop_rollout(dyn, ctrl, x0, refs, 0.5, 0.1)
    torch.testing.assert_close(closed_loop_rollout(dyn, ctrl, x0, lambda _: queue.pop(0), 0.5, 0.1, steps=5), expected)
    # The function is called on what the controller sees: the perturbed state with observation noise.
    seen = []
    noise = StateNoiseInjection(1.0, "initial", "observation", generator=torch.Generator().manual_seed(0))
    closed_loop_rollout(dyn, ctrl, x0, lambda x: seen.append(x) or x, 0.5, 0.1, noise=noise, steps=2)
    perturbed = x0 + torch.randn(x0.shape, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(seen[0], perturbed)
    with pytest.raises(ValueError, match="steps"):
        closed_loop_rollout(dyn, ctrl, x0, lambda x: x, 0.5, 0.1)
    with pytest.raises(ValueError, match="steps"):
        closed_loop_rollout(dyn, ctrl, x0, refs, 0.5, 0.1, steps=5)


def test_nu_is_linear_in_the_gain() -> None:
    """Eq. (5): doubling K_n acts as tracking a reference twice as far; the training gain only scales the input."""
    ctrl = NDIController(3, 2, hidden=(8,), train_gain=0.1)
    ctrl.step_scale.fill_(0.5)
    x, ref = torch.randn(4, 3), torch.randn(4, 3)
    torch.testing.assert_close(ctrl.track(x, ref, 2.0), ctrl.track(x, x + 2.0 * (ref - x), 1.0))
    assert not torch.allclose(ctrl.track(x, ref, 2.0), ctrl.track(x, ref, 1.0))
    scaled = NDIController(3, 2, hidden=(8,), train_gain=1.0)
    scaled.load_state_dict(ctrl.state_dict())
    torch.testing.assert_close(scaled.track(x, ref, 10.0), ctrl.track(x, ref, 1.0))  # same nu / K_train
