"""Tests of goal-conditioned observations (:mod:`sb3_rmbil.goals`): Dict spaces, DictObs demonstrations, the policy."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from imitation.data import types
from stable_baselines3.common.env_util import make_vec_env

from sb3_rmbil import RMBIL, demos, goals

pytest.importorskip("gymnasium_robotics")

ENV = "FetchReach-v2"
#: The tiny preset with one short epoch per phase: these tests check the plumbing, not the quality (benchmarks do).
QUICK = dict(preset="tiny", windows_per_epoch=256, dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1)


@pytest.fixture(scope="module")
def fetch_model() -> RMBIL:
    torch.manual_seed(0)
    env = gym.make(ENV)
    model = RMBIL(
        demos.load(ENV, 3),
        observation_space=env.observation_space,
        action_space=env.action_space,
        rng=np.random.default_rng(0),
        sample_period=0.04,
        **QUICK,
    )
    return model.learn(progress_bar=False)


def test_the_state_is_observation_then_goal() -> None:
    space = gym.make(ENV).observation_space
    flat = goals.flat_space(space)
    assert flat.shape == (13,) and goals.goal_dim(space) == 3
    obs = {"observation": np.arange(10.0), "achieved_goal": np.full(3, -1.0), "desired_goal": np.array([7.0, 8, 9])}
    np.testing.assert_array_equal(goals.flatten(obs), [*range(10), 7, 8, 9])
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    assert goals.flatten(batch).shape == (2, 13)
    assert goals.space_from_json(goals.space_to_json(space)) == space


def test_other_dict_spaces_are_refused_with_the_fix() -> None:
    with pytest.raises(TypeError, match="goal-conditioned Dict with keys.*FlattenObservation"):
        RMBIL(observation_space=spaces.Dict({"a": spaces.Box(-1, 1, (2,))}), action_space=spaces.Box(-1, 1, (1,)))
    bad = spaces.Dict({k: spaces.Box(-1, 1, (2, 2)) for k in goals.GOAL_KEYS})
    with pytest.raises(TypeError, match="'observation' space .* must be a 1-D Box"):
        goals.check_goal_space(bad)


def test_dict_demonstrations_build_a_goal_model_without_spaces() -> None:
    model = RMBIL(demos.load(ENV, 2), **QUICK)
    assert model.goal_space is not None and model.observation_space.shape == (13,)
    assert model.dynamics.static_dims == 3
    assert isinstance(model.policy, goals.GoalConditionedPolicy)


def test_the_two_kinds_of_data_do_not_mix() -> None:
    flat = [
        types.Trajectory(obs=np.zeros((11, 13), np.float32), acts=np.zeros((10, 4), np.float32), infos=None, terminal=True)
    ]
    with pytest.raises(TypeError, match="built for a flat Box observation space.*Dict observation space"):
        RMBIL(demos.load(ENV, 1), observation_space=spaces.Box(-np.inf, np.inf, (13,)), **QUICK)
    with pytest.raises(TypeError, match="takes goal-conditioned Dict observations"):
        RMBIL(demos.load(ENV, 1), **QUICK).set_demonstrations(flat)
    with pytest.raises(TypeError, match="some flat ones"):
        RMBIL([*demos.load(ENV, 1), *flat], **QUICK)


def test_the_goal_does_not_move_and_is_not_read_by_the_dynamics(fetch_model: RMBIL) -> None:
    x = torch.randn(8, 13)
    u = torch.randn(8, 4)
    nxt = fetch_model.dynamics.step(x, u, fetch_model.sample_period)
    torch.testing.assert_close(nxt[:, 10:], x[:, 10:])
    other_goal = x.clone()
    other_goal[:, 10:] += 5.0
    torch.testing.assert_close(fetch_model.dynamics.step(other_goal, u, 0.04)[:, :10], nxt[:, :10])


def test_noise_injection_does_not_perturb_the_goal(fetch_model: RMBIL, monkeypatch) -> None:
    from sb3_rmbil import rmbil as rmbil_module

    moves = []

    class Spy(rmbil_module.StateNoiseInjection):
        def __call__(self, x: torch.Tensor, step: int) -> torch.Tensor:
            out = super().__call__(x, step)
            moves.append((out - x).abs().amax(dim=0))
            return out

    monkeypatch.setattr(rmbil_module, "StateNoiseInjection", Spy)
    model = fetch_model.with_settings(sigma_x=0.5)
    model.train_robust(1, progress_bar=False)
    moved = torch.stack(moves).amax(dim=0)
    assert torch.all(moved[:10] > 0.1) and torch.all(moved[10:] == 0)
    # With noise on the action the goal is untouched too: the noise has the action's shape and moves every entry.
    moves.clear()
    model = fetch_model.with_settings(sigma_x=0.5, noise_target="action")
    model.train_robust(1, progress_bar=False)
    moved = torch.stack(moves).amax(dim=0)
    assert moved.shape == (model.action_space.shape[0],) and torch.all(moved > 0.1)


def test_generator_noise_does_not_perturb_the_goal(fetch_model: RMBIL, monkeypatch) -> None:
    model = fetch_model.with_settings(generator_noise=0.5)
    conditions = []
    original = model.generator.loss

    def spy(x: torch.Tensor, c: torch.Tensor, kl_weight: float = 1.0, actions: torch.Tensor | None = None):
        conditions.append(c.detach().clone())
        return original(x, c, kl_weight, actions)

    monkeypatch.setattr(model.generator, "loss", spy)
    model.train_generator(1, progress_bar=False)
    goals_seen = torch.cat([c[:, 10:] for c in conditions])
    observations_seen = torch.cat([c[:, :10] for c in conditions])
    states = model._data.states
    assert torch.isin(goals_seen, states[:, 10:]).all()  # every goal value seen is a demonstrated one
    assert not torch.isin(observations_seen, states[:, :10]).any()


def test_with_settings_rebuilds_the_windows_of_a_goal_model(fetch_model: RMBIL) -> None:
    held_out = fetch_model.with_settings(validation_fraction=0.3, horizon=3)
    assert held_out._val is not None and held_out._data.states.shape[-1] == 13
    assert held_out.train_generator(1, progress_bar=False).status in ("max_epochs", "converged")


def test_policy_takes_the_envs_dict_observations(fetch_model: RMBIL) -> None:
    env = gym.make(ENV)
    obs, _ = env.reset(seed=0)
    action, _ = fetch_model.policy.predict(obs, deterministic=True)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1)
    venv = make_vec_env(ENV, n_envs=2, seed=0)
    batch = venv.reset()
    actions, _ = fetch_model.policy.predict(batch, deterministic=True)
    assert actions.shape == (2, 4)
    one = {k: v[0] for k, v in batch.items()}
    np.testing.assert_allclose(actions[0], fetch_model.policy.predict(one, deterministic=True)[0], atol=1e-6)
    # The goal matters: another goal, another action.
    moved = dict(obs, desired_goal=obs["desired_goal"] + 0.1)
    assert not np.allclose(fetch_model.policy.predict(moved, deterministic=True)[0], action)
    with pytest.raises(ValueError, match="NaN or inf"):
        fetch_model.policy.predict(dict(obs, desired_goal=np.full(3, np.nan)), deterministic=True)
    fetch_model.policy.gain = 1.0
    assert fetch_model.policy.gain == 1.0 == fetch_model.policy.flat_policy.gain
    fetch_model.policy.gain = fetch_model.config.gain


def test_trajectory_loop_carries_the_flat_reference(fetch_model: RMBIL) -> None:
    """The goal policy hands the state to the flat policy: one flat reference ``[observation, desired_goal]`` per env."""
    policy = fetch_model.policy
    batch = make_vec_env(ENV, n_envs=2, seed=0).reset()
    error_actions, _ = policy.predict(batch, deterministic=True)
    try:
        policy.outer_loop = "trajectory"
        assert policy.flat_policy.outer_loop == "trajectory" and policy.carries_state
        actions, state = policy.predict(batch, deterministic=True)
        np.testing.assert_allclose(actions, error_actions, atol=1e-6)  # no state yet: the error loop's step
        assert len(state) == 1 and state[0].shape == (2, policy.flat_policy.observation_space.shape[0])
        policy.gain = 1.0
        moved, _ = policy.predict(batch, state=(state[0] + 0.05,), deterministic=True)
        assert not np.allclose(moved, actions)
        policy.position_dims = [0, 1, 2]
        policy.outer_loop = "kinematic"
        assert policy.flat_policy.position_dims == (0, 1, 2) and policy.carries_state
    finally:
        policy.outer_loop, policy.gain = "error", fetch_model.config.gain
        policy.position_dims = None


def test_save_and_load_keep_the_dict_space(fetch_model: RMBIL, tmp_path) -> None:
    path = fetch_model.save(tmp_path / "goal.zip")
    loaded = RMBIL.load(path, device="cpu")
    assert loaded.goal_space == fetch_model.goal_space and loaded.dynamics.static_dims == 3
    obs, _ = gym.make(ENV).reset(seed=3)
    np.testing.assert_array_equal(
        loaded.policy.predict(obs, deterministic=True)[0], fetch_model.policy.predict(obs, deterministic=True)[0]
    )


def test_an_ensemble_of_goal_models_acts_on_dict_observations(tmp_path) -> None:
    from sb3_rmbil import RMBILEnsemble

    ensemble = RMBILEnsemble(demos.load(ENV, 2), n_members=2, seeds=[0, 1], **QUICK)
    ensemble.learn(progress_bar=False)
    obs, _ = gym.make(ENV).reset(seed=0)
    members = [m.policy.predict(obs, deterministic=True)[0] for m in ensemble.members]
    action, _ = ensemble.policy.predict(obs, deterministic=True)
    np.testing.assert_allclose(action, np.mean(members, axis=0), atol=1e-6)
    loaded = RMBILEnsemble.load(ensemble.save(tmp_path / "e.zip"))
    np.testing.assert_array_equal(loaded.policy.predict(obs, deterministic=True)[0], action)


def test_from_parts_keeps_the_goal_space(fetch_model: RMBIL) -> None:
    """MBIL on a goal model's Neural ODE: the new model takes the same Dict observations."""
    mbil = RMBIL.from_parts(demos.load(ENV, 3), dynamics_from=fetch_model, sigma_x=0.0, **QUICK)
    assert mbil.goal_space == fetch_model.goal_space and isinstance(mbil.policy, goals.GoalConditionedPolicy)
