"""RMBIL's training options: the horizon curriculum, the controller's horizon, the CVAE's options (noise, weight
decay, action consistency, members, the reachable generator), ensembles of Neural ODEs and the epoch's cost."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch
from imitation.data import types

from sb3_rmbil import RMBIL
from sb3_rmbil.controller import closed_loop_rollout
from sb3_rmbil.generator import ReachableGenerator
from sb3_rmbil.noise_injection import StateNoiseInjection
from tests import input_affine
from tests.harness_settings import FAST


@pytest.fixture(scope="module")
def demos() -> list[types.Trajectory]:
    return input_affine.demonstrations(n_episodes=2, seed=3)


def test_horizon_curriculum_grows_to_the_full_horizon(demos) -> None:
    model = RMBIL(demos, **{**FAST, "horizon": 6, "horizon_curriculum": 5})
    seen = []
    original = model._tracking_loss

    def spy(batch, noise):
        seen.append(model._controller_horizon)
        return original(batch, noise)

    model._tracking_loss = spy
    model.train_controller(7, progress_bar=False)
    assert seen[0] == 1 and seen[-1] == 6 and sorted(seen) == seen
    assert model._controller_horizon == 6  # reset after the phase


def test_controller_horizon_lengthens_the_controller_windows_only(demos, tmp_path) -> None:
    longer = RMBIL(demos, rng=np.random.default_rng(3), **{**FAST, "horizon": 4, "controller_horizon": 7})
    base = RMBIL(demos, rng=np.random.default_rng(3), **{**FAST, "horizon": 4})
    for model in (longer, base):
        model.train_dynamics(progress_bar=False)
    for a, b in zip(longer.dynamics.parameters(), base.dynamics.parameters(), strict=True):
        assert torch.equal(a, b)  # phase 1 keeps its horizon and its windows
    # every controller window lies inside one demonstration: 3 fewer starts a demonstration than phase 1's
    assert len(longer._ctrl_data.starts) == len(longer._data.starts) - 3 * len(demos)
    seen, windows = [], longer._ctrl_data.windows
    longer._ctrl_data.windows = lambda idx, horizon: seen.append((idx, horizon)) or windows(idx, horizon)
    longer.train_controller(1, progress_bar=False)
    longer.train_robust(1, progress_bar=False)
    del longer._ctrl_data.windows
    assert seen and {h for _, h in seen} == {7}
    assert all(bool(torch.isin(idx, longer._ctrl_data.starts).all()) for idx, _ in seen)
    # the same fit as a copy given the longer horizon after phase 1 (the route of hopper_horizon_probe)
    copy_ = base.with_settings(horizon=7)
    copy_.train_controller(1, progress_bar=False)
    copy_.train_robust(1, progress_bar=False)
    for a, b in zip(longer.controller.parameters(), copy_.controller.parameters(), strict=True):
        assert torch.equal(a, b)
    longer.save(tmp_path / "m.zip")
    assert RMBIL.load(tmp_path / "m.zip").config.controller_tau == 7
    with pytest.raises(ValueError, match="controller_horizon"):
        RMBIL(demos, **{**FAST, "controller_horizon": 0})
    with pytest.raises(ValueError, match="controller_horizon"):
        RMBIL(demos, **{**FAST, "controller_horizon": len(demos[0].acts) + 1})


def test_generator_noise_option_trains(demos) -> None:
    model = RMBIL(demos, **{**FAST, "generator_noise": 0.3})
    assert model.train_generator(2, progress_bar=False).status in ("max_epochs", "converged")
    with pytest.raises(ValueError, match="generator_noise"):
        RMBIL(demos, **{**FAST, "generator_noise": -1.0})


def test_generator_weight_decay_shrinks_the_cvae_only(demos) -> None:
    norms = {}
    for decay in (0.0, 5.0):
        model = RMBIL(demos, rng=np.random.default_rng(3), **{**FAST, "generator_weight_decay": decay})
        dynamics_before = [p.clone() for p in model.dynamics.parameters()]
        model.train_generator(10, progress_bar=False)
        norms[decay] = sum(float(p.norm()) for p in model.generator.parameters())
        assert all(torch.equal(a, b) for a, b in zip(dynamics_before, model.dynamics.parameters(), strict=True))
    assert norms[5.0] < 0.8 * norms[0.0]
    with pytest.raises(ValueError, match="generator_weight_decay"):
        RMBIL(demos, **{**FAST, "generator_weight_decay": -1.0})


def test_generator_action_consistency_pulls_the_policy_toward_the_expert_actions(demos) -> None:
    errors = {}
    for weight in (0.0, 10.0):
        model = RMBIL(demos, rng=np.random.default_rng(3), **{**FAST, "generator_action_consistency": weight})
        model.train_dynamics(progress_bar=False)
        model.train_controller(progress_bar=False)
        controller_before = [p.clone() for p in model.controller.parameters()]
        model.train_generator(10, progress_bar=False)
        assert all(torch.equal(a, b) for a, b in zip(controller_before, model.controller.parameters(), strict=True))
        with torch.no_grad():
            errors[weight] = float(model._policy_action_mse(model._require_data().pairs, model.normalized_action_bounds()))
    assert errors[10.0] < 0.7 * errors[0.0]
    with pytest.raises(ValueError, match="generator_action_consistency"):
        RMBIL(demos, **{**FAST, "generator_action_consistency": -1.0})


def _perturbed_rollout_error(model: RMBIL, sigma: float) -> float:
    """State error of the deployed policy, rolled out through the model from perturbed demonstrated states."""
    windows, tau = model._ctrl_data, model.config.controller_tau
    states, _ = windows.windows(windows.starts, tau)
    noise = StateNoiseInjection(sigma, "initial", "state", generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        pred, _ = closed_loop_rollout(
            model.dynamics,
            model.controller,
            states[:, 0],
            lambda x: model.generator.reference(x, deterministic=True),
            model.config.gain,
            model.sample_period,
            noise=noise,
            action_bounds=model.normalized_action_bounds(),
            steps=tau,
        )
    return float(torch.mean((pred - states[:, 1:]) ** 2))


def test_generator_closed_loop_refinement_trains_the_generator_on_the_policys_rollouts(demos, monkeypatch) -> None:
    refined = RMBIL(demos, rng=np.random.default_rng(3), **{**FAST, "generator_closed_loop_epochs": 2})
    assert [r.phase for r in refined.learn(progress_bar=False).history][-2:] == ["generator", "generator_closed_loop"]
    model = RMBIL(demos, rng=np.random.default_rng(3), **{**FAST, "generator_closed_loop_lr": 3e-2})
    assert model.learn(progress_bar=False).history[-1].phase == "generator"  # the default (0 epochs) does not run it
    # The rollout term alone (on this tiny fit the CVAE's own loss dominates the sum).
    monkeypatch.setattr(model, "_generator_loss_fn", lambda: lambda batch: torch.zeros(()))
    model.config = dataclasses.replace(model.config, generator_closed_loop_sigma=0.0)
    perturbed = copy.deepcopy(model)
    perturbed.config = dataclasses.replace(model.config, generator_closed_loop_sigma=0.3)
    clean_loss = copy.deepcopy(model).train_generator_closed_loop(1, progress_bar=False).loss
    assert perturbed.train_generator_closed_loop(1, progress_bar=False).loss > 5 * clean_loss  # first states perturbed
    frozen = [p.clone() for p in (*model.controller.parameters(), *model.dynamics.parameters())]
    before = _perturbed_rollout_error(model, 0.0)
    result = model.train_generator_closed_loop(30, progress_bar=False)
    assert result.epochs == 30 and _perturbed_rollout_error(model, 0.0) < 0.7 * before  # measured: 0.50x (halved)
    unchanged = (*model.controller.parameters(), *model.dynamics.parameters())
    assert all(torch.equal(a, b) for a, b in zip(frozen, unchanged, strict=True))
    with pytest.raises(ValueError, match="generator_closed_loop_sigma"):
        RMBIL(demos, **{**FAST, "generator_closed_loop_sigma": -0.1})
    with pytest.raises(ValueError, match="generator_closed_loop_lr"):
        RMBIL(demos, **{**FAST, "generator_closed_loop_lr": 0.0})


def test_generator_members_train_an_ensemble_of_cvaes_that_save_and_load(demos, tmp_path) -> None:
    model = RMBIL(demos, rng=np.random.default_rng(3), **{**FAST, "generator_members": 3})
    members = model.generator.members
    assert len(members) == 3 and model.policy.generator is model.generator
    for member in members:  # every member gets the demonstrations' step spread, not only the first
        torch.testing.assert_close(member.step_scale, model.controller.step_scale)
    before = [[p.clone() for p in m.parameters()] for m in members]
    assert not torch.equal(before[0][0], before[1][0])  # their own initial weights
    model.train_generator(2, progress_bar=False)
    for member, weights in zip(members, before, strict=True):
        assert not all(torch.equal(a, b) for a, b in zip(weights, member.parameters(), strict=True))
    obs = np.asarray(demos[0].obs[:4], np.float32)
    model.save(tmp_path / "m.zip")
    loaded = RMBIL.load(tmp_path / "m.zip")
    assert loaded.config.generator_members == 3 and len(loaded.generator.members) == 3
    np.testing.assert_array_equal(
        loaded.policy.predict(obs, deterministic=True)[0], model.policy.predict(obs, deterministic=True)[0]
    )
    with pytest.raises(ValueError, match="generator_members"):
        RMBIL(demos, **{**FAST, "generator_members": 0})


def test_dynamics_members_train_every_member_on_every_window_and_save_and_load(demos, tmp_path) -> None:
    model = RMBIL(demos, rng=np.random.default_rng(3), **{**FAST, "dynamics_members": 3})
    members = model.dynamics.field.members
    before = [[p.clone() for p in m.parameters()] for m in members]
    starts, rollout = [], model.dynamics.rollout
    model.dynamics.rollout = lambda x0, *args: starts.append(x0.detach()) or rollout(x0, *args)
    model.train_dynamics(1, progress_bar=False)
    del model.dynamics.rollout
    for x0 in starts:  # phase 1 gives every member every window: each window's start thrice in a row
        assert len(x0) % 3 == 0 and torch.equal(x0[0::3], x0[1::3]) and torch.equal(x0[0::3], x0[2::3])
    for member, weights in zip(members, before, strict=True):
        assert not any(torch.equal(a, b) for a, b in zip(weights, member.parameters(), strict=True))
    model.learn(progress_bar=False)
    obs = np.asarray(demos[0].obs[:4], np.float32)
    model.save(tmp_path / "m.zip")
    loaded = RMBIL.load(tmp_path / "m.zip")
    assert loaded.config.dynamics_members == 3 and len(loaded.dynamics.field.members) == 3
    for a, b in zip(model.dynamics.parameters(), loaded.dynamics.parameters(), strict=True):
        torch.testing.assert_close(a, b)
    np.testing.assert_array_equal(
        loaded.policy.predict(obs, deterministic=True)[0], model.policy.predict(obs, deterministic=True)[0]
    )
    with pytest.raises(ValueError, match="dynamics_members"):
        RMBIL(demos, **{**FAST, "dynamics_members": 0})
    with pytest.raises(ValueError, match="dynamics_members=1"):
        RMBIL(demos, **{**FAST, "dynamics_members": 2, "generator_kind": "reachable"})


def test_the_reachable_generator_learns_the_actions_through_the_frozen_model_and_saves_once(demos, tmp_path) -> None:
    model = RMBIL(demos, rng=np.random.default_rng(3), **{**FAST, "generator_kind": "reachable"})
    gen = model.generator
    assert isinstance(gen, ReachableGenerator) and gen.dynamics is model.dynamics
    torch.testing.assert_close(gen.step_scale, model.controller.step_scale)
    low, high = model.normalized_action_bounds()
    torch.testing.assert_close(gen.action_low, low)
    torch.testing.assert_close(gen.action_high, high)
    model.train_dynamics(progress_bar=False)
    model.train_controller(progress_bar=False)
    data = model._require_data()
    x, acts = data.states[data.pairs], data.actions[data.pairs]

    def action_error() -> float:
        with torch.no_grad():
            return float(torch.mean((gen.action(x) - acts) ** 2))

    before, dynamics_before = action_error(), [p.clone() for p in model.dynamics.parameters()]
    model.train_generator(10, progress_bar=False)
    assert action_error() < 0.5 * before
    assert all(torch.equal(a, b) for a, b in zip(dynamics_before, model.dynamics.parameters(), strict=True))
    with torch.no_grad():  # the reference is the model one sample ahead under the proposed action
        torch.testing.assert_close(gen.reference(x), model.dynamics.step(x, gen.action(x), model.sample_period))
    assert not any("dynamics" in k for k in gen.state_dict())  # the model is saved once
    obs = np.asarray(demos[0].obs[:4], np.float32)
    model.save(tmp_path / "m.zip")
    loaded = RMBIL.load(tmp_path / "m.zip")
    assert loaded.config.generator_kind == "reachable" and loaded.generator.dynamics is loaded.dynamics
    np.testing.assert_array_equal(
        loaded.policy.predict(obs, deterministic=True)[0], model.policy.predict(obs, deterministic=True)[0]
    )
    with pytest.raises(ValueError, match="generator kind 'vae'"):
        RMBIL(demos, **{**FAST, "generator_kind": "vae"})


def test_windows_per_epoch_fixes_the_cost_of_an_epoch(demos) -> None:
    model = RMBIL(demos, **{**FAST, "windows_per_epoch": 3 * 256, "batch_size": 256})
    assert model.train_dynamics(2, progress_bar=False).batches == 6
    with pytest.raises(ValueError, match="windows_per_epoch"):
        RMBIL(demos, **{**FAST, "windows_per_epoch": 0})
