"""The inference policy's outer loops (``sb3_rmbil.policies``): Eq. (5), the feed-forward ``"trajectory"`` loop and
its cascade on the positions, ``"kinematic"``."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
import torch
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_rmbil import RMBIL
from sb3_rmbil.policies import OUTER_LOOPS, RMBILPolicy, check_position_dims
from tests import input_affine


@pytest.fixture
def policy(affine_mbil) -> RMBILPolicy:
    """A copy of the toy fit's policy, free to change."""
    return copy.deepcopy(affine_mbil.policy)


@pytest.fixture
def obs(affine_demos) -> np.ndarray:
    return np.stack([t.obs[3] for t in affine_demos[:4]]).astype(np.float32)


def test_outer_loops_are_registered_and_checked(policy) -> None:
    assert sorted(OUTER_LOOPS) == ["error", "kinematic", "trajectory"]
    assert policy.outer_loop == "error" and not policy.carries_state
    with pytest.raises(ValueError, match="Unknown outer loop 'feedforward'; valid names are"):
        policy.outer_loop = "feedforward"
    policy.outer_loop = "trajectory"
    assert policy.carries_state


def test_trajectory_loop_on_the_data_asks_for_the_proposed_step_whatever_the_gain(policy, obs) -> None:
    train_gain = policy.controller.train_gain
    policy.gain = train_gain
    error_actions, error_state = policy.predict(obs, deterministic=True)
    assert error_state is None
    policy.outer_loop = "trajectory"
    for gain in (0.1, 1.0, 10.0):
        policy.gain = gain
        first, state = policy.predict(obs, deterministic=True)  # no state: the reference starts on the state
        on_data, _ = policy.predict(obs, state=(obs.copy(),), deterministic=True)  # last reference == the state
        np.testing.assert_allclose(first, error_actions, atol=1e-6)
        np.testing.assert_allclose(on_data, error_actions, atol=1e-5)
        np.testing.assert_allclose(state[0], policy.reference(torch.as_tensor(obs)).detach().numpy(), atol=1e-6)


def test_trajectory_loop_decays_the_error_to_the_last_reference_at_the_gain(policy, obs) -> None:
    policy.outer_loop = "trajectory"
    last = obs + 0.3  # a reference the states have fallen behind
    with torch.no_grad():
        x = policy.obs_normalizer(torch.as_tensor(obs))
        r = policy.obs_normalizer(torch.as_tensor(last))
        proposed = policy.generator.reference(x, True)
    for gain in (0.5, 2.0):
        policy.gain = gain
        with torch.no_grad():
            expected = policy.controller.track(x, proposed + np.exp(-gain) * (x - r), policy.controller.train_gain)
        actions, _ = policy.predict(obs, state=(last,), deterministic=True)
        low, high = policy.action_space.low, policy.action_space.high
        np.testing.assert_allclose(actions, np.clip(policy.act_normalizer.inverse(expected).numpy(), low, high), atol=1e-5)
    policy.gain = 1.0
    far, _ = policy.predict(obs, state=(last,), deterministic=True)
    fresh, _ = policy.predict(obs, deterministic=True)
    assert np.abs(far - fresh).max() > 1e-3  # the carried reference changes the action


def test_kinematic_loop_needs_valid_position_dims(policy) -> None:
    assert policy.position_dims is None
    with pytest.raises(ValueError, match="set policy.position_dims first"):
        policy.outer_loop = "kinematic"
    assert policy.outer_loop == "error"
    for bad in ([], [0, 0], [2], [-1], [0.5], [True]):
        with pytest.raises(ValueError, match="position_dims must be"):
            policy.position_dims = bad
    policy.position_dims = np.array([0])
    assert policy.position_dims == (0,)
    policy.outer_loop = "kinematic"
    assert policy.carries_state
    with pytest.raises(ValueError, match="needs position_dims"):
        policy.position_dims = None
    assert check_position_dims(range(2), 2) == (0, 1)


def test_kinematic_loop_carries_the_error_of_the_positions_only(policy, obs) -> None:
    policy.position_dims = [0]
    policy.outer_loop = "kinematic"
    last = obs + 0.3
    with torch.no_grad():
        x = policy.obs_normalizer(torch.as_tensor(obs))
        r = policy.obs_normalizer(torch.as_tensor(last))
        proposed = policy.generator.reference(x, True)
    carried = torch.tensor([1.0, 0.0])
    low, high = policy.action_space.low, policy.action_space.high
    for gain in (0.5, 2.0):
        policy.gain = gain
        with torch.no_grad():
            target = proposed + np.exp(-gain) * carried * (x - r)
            expected = policy.controller.track(x, target, policy.controller.train_gain)
        actions, state = policy.predict(obs, state=(last,), deterministic=True)
        np.testing.assert_allclose(actions, np.clip(policy.act_normalizer.inverse(expected).numpy(), low, high), atol=1e-5)
        np.testing.assert_allclose(state[0], policy.reference(torch.as_tensor(obs)).detach().numpy(), atol=1e-6)
    velocity_on_time = np.stack([last[:, 0], obs[:, 1]], axis=1)  # the same position error, no velocity error
    moved_velocity, _ = policy.predict(obs, state=(velocity_on_time,), deterministic=True)
    only_position, _ = policy.predict(obs, state=(last,), deterministic=True)
    np.testing.assert_allclose(moved_velocity, only_position, atol=1e-6)  # the velocity's error is not carried
    fresh, _ = policy.predict(obs, deterministic=True)
    assert np.abs(only_position - fresh).max() > 1e-3  # the position's is


def test_kinematic_loop_on_every_dim_is_the_trajectory_loop(policy, obs) -> None:
    last = obs + 0.3
    policy.gain = 0.7
    policy.outer_loop = "trajectory"
    trajectory, _ = policy.predict(obs, state=(last,), deterministic=True)
    policy.position_dims = [0, 1]
    policy.outer_loop = "kinematic"
    kinematic, _ = policy.predict(obs, state=(last,), deterministic=True)
    np.testing.assert_array_equal(kinematic, trajectory)


def test_episode_start_resets_the_reference_of_its_rows(policy, obs) -> None:
    policy.outer_loop, policy.gain = "trajectory", 1.0
    last = obs + 0.3
    fresh, _ = policy.predict(obs, deterministic=True)
    carried, _ = policy.predict(obs, state=(last,), deterministic=True)
    starts = np.array([True, False, True, False])
    mixed, _ = policy.predict(obs, state=(last,), episode_start=starts, deterministic=True)
    np.testing.assert_allclose(mixed[starts], fresh[starts], atol=1e-6)
    np.testing.assert_allclose(mixed[~starts], carried[~starts], atol=1e-6)


def test_a_state_of_other_envs_is_refused(policy, obs) -> None:
    policy.outer_loop = "trajectory"
    with pytest.raises(ValueError, match="pass back the state that predict returned"):
        policy.predict(obs, state=(obs[:2],), deterministic=True)


def _large_gain_is_the_error_loop_and_a_small_one_is_not(policy, run, rtol: float = 0.0, atol: float = 0.0) -> None:
    """``run()`` (episodes through a rollout API) with the trajectory loop at ``K_n`` = 30 equals the ``"error"`` loop
    at the training gain, and at 0.05 differs by ten times the tolerance: the API passed the state back."""
    policy.gain = policy.controller.train_gain
    error = run()
    policy.outer_loop, policy.gain = "trajectory", 30.0
    np.testing.assert_allclose(run(), error, rtol=rtol, atol=atol)
    policy.gain = 0.05
    assert not np.allclose(run(), error, rtol=10 * rtol, atol=10 * atol)


def test_evaluate_policy_carries_the_state(policy) -> None:
    """SB3's ``evaluate_policy`` passes the state back: the trajectory loop at a very large gain acts as the
    ``"error"`` loop at the training gain, and at a small one it does not."""

    def returns() -> list[float]:
        venv = DummyVecEnv([input_affine.InputAffineEnv] * 2)
        venv.seed(5)
        rewards, _ = evaluate_policy(
            policy, venv, n_eval_episodes=4, deterministic=True, return_episode_rewards=True, warn=False
        )
        return rewards

    _large_gain_is_the_error_loop_and_a_small_one_is_not(policy, returns, rtol=1e-4)


def test_outer_loop_survives_save_and_load_and_old_files_read_as_error(tmp_path, affine_mbil) -> None:
    model = copy.deepcopy(affine_mbil)
    model.policy.outer_loop, model.policy.gain = "trajectory", 2.0
    loaded = RMBIL.load(model.save(tmp_path / "traj"))
    assert loaded.policy.outer_loop == "trajectory" and loaded.policy.gain == 2.0
    meta, state = model.archive_parts()
    del meta["outer_loop"]  # a file written before the outer loop existed
    assert RMBIL.from_archive_parts(meta, state, "cpu").policy.outer_loop == "error"
    model.policy.position_dims = [1]
    model.policy.outer_loop = "kinematic"
    loaded = RMBIL.load(model.save(tmp_path / "kinematic"))
    assert loaded.policy.outer_loop == "kinematic" and loaded.policy.position_dims == (1,)
    meta, state = model.archive_parts()
    del meta["position_dims"], meta["outer_loop"]  # a file written before the kinematic loop existed
    assert RMBIL.from_archive_parts(meta, state, "cpu").policy.position_dims is None


def test_imitation_rollout_carries_the_state(policy) -> None:
    """``imitation``'s ``rollout`` passes the state back too: at a very large gain the trajectory loop's episodes are
    the ``"error"`` loop's, and at a small one they are not."""
    from imitation.data import rollout
    from imitation.data.wrappers import RolloutInfoWrapper

    def actions() -> np.ndarray:
        venv = DummyVecEnv([lambda: RolloutInfoWrapper(input_affine.InputAffineEnv())] * 2)
        venv.seed(3)
        trajs = rollout.rollout(
            policy, venv, rollout.make_min_episodes(2), rng=np.random.default_rng(0), deterministic_policy=True
        )
        return np.concatenate([t.acts for t in trajs[:2]])

    _large_gain_is_the_error_loop_and_a_small_one_is_not(policy, actions, atol=1e-4)


def test_a_stateful_policy_called_without_its_state_warns_once(policy, obs) -> None:
    policy.outer_loop, policy.gain = "trajectory", 1.0
    _, state = policy.predict(obs, deterministic=True)  # a first step: no state yet, no warning
    policy.predict(obs, state=state, deterministic=True)
    policy.predict(obs, episode_start=np.ones(len(obs), bool), deterministic=True)  # every row starts: fine
    policy.predict(obs, deterministic=True)
    with pytest.warns(UserWarning, match="got none twice in a row"):
        policy.predict(obs, deterministic=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        policy.predict(obs, deterministic=True)  # warned once only
        policy.outer_loop = "error"
        policy.predict(obs, deterministic=True)
        policy.predict(obs, deterministic=True)  # the stateless loop never warns


def test_set_training_mode_reaches_every_submodule(policy, obs) -> None:
    policy.set_training_mode(True)
    assert all(m.training for m in policy.modules())
    policy.predict(obs, deterministic=True)  # SB3's predict puts the policy in eval mode
    assert not any(m.training for m in policy.modules())
    policy.controller.net[0].train()  # one layer flipped on its own is still found
    policy.set_training_mode(False)
    assert not any(m.training for m in policy.modules())
