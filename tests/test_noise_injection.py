"""Noise injection: the perturbation itself, and Proposition 3.2's robustness (test (c) of the core issue)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb3_rmbil.noise_injection import StateNoiseInjection, goal_exempt
from tests import input_affine


class _DisturbedEnv(input_affine.InputAffineEnv):
    """The test system with 40% weaker actuators and a constant push: a world the demonstrations never showed."""

    def step(self, action):
        u = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -input_affine.U_MAX, input_affine.U_MAX)
        self._x = np.clip(input_affine.step(self._x, 0.6 * u + np.array([0.3, -0.3])), -5.0, 5.0)
        self._t += 1
        reward = -float((np.linalg.norm(self._x) - 1.0) ** 2)
        return self._x.astype(np.float32), reward, False, self._t >= input_affine.HORIZON, {}


def _mean_return(model, env, n: int = 10) -> float:
    return float(
        np.mean(
            [
                input_affine.run_policy(lambda o: model.policy.predict(o, deterministic=True)[0], env, 900 + s)[0]
                for s in range(n)
            ]
        )
    )


def test_noise_injection_recovers_better_than_mbil_under_disturbance(affine_pair) -> None:
    """(c): same dynamics, same phase-2 controller, same extra epochs; only the noise differs (Prop. 3.2)."""
    mbil, rmbil = affine_pair
    env = _DisturbedEnv()
    r_mbil, r_rmbil = _mean_return(mbil, env), _mean_return(rmbil, env)
    # Measured: MBIL about -1500 (it loses the circle), RMBIL about -26. Both are about -2 on the undisturbed system.
    assert r_rmbil > 0.5 * r_mbil, (r_mbil, r_rmbil)
    # ... and better than doing nothing, which the push alone makes about -42 (measured: RMBIL about -26).
    nothing = float(np.mean([input_affine.run_policy(lambda o: np.zeros(2, np.float32), env, 900 + s)[0] for s in range(10)]))
    assert r_rmbil > nothing + 5.0, (r_rmbil, nothing)


def test_modes_and_zero_sigma() -> None:
    x = torch.zeros(1000, 3)
    gen = torch.Generator().manual_seed(0)
    every = StateNoiseInjection(0.5, "every_step", generator=gen)
    assert abs(every(x, 0).std().item() - 0.5) < 0.03 and every(x, 3).abs().sum() > 0
    initial = StateNoiseInjection(0.5, "initial", generator=gen)
    assert initial(x, 0).abs().sum() > 0 and torch.equal(initial(x, 1), x)
    assert torch.equal(StateNoiseInjection(0.0)(x, 0), x)


def test_bad_noise_settings_raise() -> None:
    with pytest.raises(ValueError, match="sigma_x"):
        StateNoiseInjection(-0.1)
    with pytest.raises(ValueError, match="Unknown noise mode .*valid names are"):
        StateNoiseInjection(0.1, mode="sometimes")
    with pytest.raises(ValueError, match="Unknown noise target .*valid names are"):
        StateNoiseInjection(0.1, target="weights")


def test_goal_exempt_zeroes_the_noise_on_a_goals_dims_only() -> None:
    assert goal_exempt(0.3, 5, 0, "cpu") == 0.3  # no goal: the scalar itself
    per_dim = goal_exempt(0.3, 5, 2, "cpu")
    assert torch.equal(per_dim, torch.tensor([0.3, 0.3, 0.3, 0.0, 0.0]))
    x = torch.zeros(1000, 5)
    noisy = StateNoiseInjection(per_dim, "every_step", generator=torch.Generator().manual_seed(0))(x, 0)
    assert torch.all(noisy[:, 3:] == 0) and torch.all(noisy[:, :3].std(0) > 0.25)
