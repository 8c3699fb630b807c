"""The RMBIL trainer's API: imitation/SB3 fit, rollout, evaluate, save/load, and every bad-input case."""

from __future__ import annotations

import io
import json
import warnings
import zipfile

import numpy as np
import pytest
import torch
from gymnasium import spaces
from imitation.data import rollout, types
from imitation.data.wrappers import RolloutInfoWrapper
from imitation.util import logger as imit_logger
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_rmbil import RMBIL
from sb3_rmbil.generator import ReachableGenerator
from sb3_rmbil.presets import SamplePeriodWarning
from tests import input_affine

FAST = dict(preset="tiny", horizon=4, dynamics_epochs=2, controller_epochs=1, robust_epochs=1, generator_epochs=1)


@pytest.fixture(scope="module")
def demos() -> list[types.Trajectory]:
    return input_affine.demonstrations(n_episodes=2, seed=3)


@pytest.fixture(scope="module")
def fitted(demos) -> RMBIL:
    torch.set_num_threads(1)
    env = input_affine.InputAffineEnv()
    return RMBIL(
        demos, observation_space=env.observation_space, action_space=env.action_space, rng=np.random.default_rng(0), **FAST
    ).learn(progress_bar=False)


def _venv() -> DummyVecEnv:
    return DummyVecEnv([lambda: RolloutInfoWrapper(input_affine.InputAffineEnv())])


def test_learn_returns_self_and_policy_is_sb3(demos) -> None:
    model = RMBIL(demos, rng=np.random.default_rng(0), **FAST)
    assert model.learn(progress_bar=False) is model
    assert isinstance(model.policy, BasePolicy)
    assert [r.phase for r in model.history] == ["dynamics", "controller", "robust", "generator"]


def test_spaces_are_inferred_from_the_demonstrations(demos) -> None:
    model = RMBIL(demos, **FAST)
    assert model.observation_space.shape == (2,) and np.all(np.isinf(model.observation_space.high))
    acts = np.concatenate([t.acts for t in demos])
    np.testing.assert_allclose(model.action_space.low, acts.min(0))
    np.testing.assert_allclose(model.action_space.high, acts.max(0))


def test_rollout_and_evaluate_policy_work_unchanged(fitted) -> None:
    venv = _venv()
    trajs = rollout.rollout(
        fitted.policy, venv, rollout.make_sample_until(min_episodes=2), rng=np.random.default_rng(0), deterministic_policy=True
    )
    assert len(trajs) >= 2 and all(len(t) == input_affine.HORIZON for t in trajs)
    # rollout really ran this policy: its recorded actions are the policy's own.
    np.testing.assert_allclose(trajs[0].acts, fitted.policy.predict(trajs[0].obs[:-1], deterministic=True)[0], atol=1e-4)
    venv.seed(123)
    returns, _ = evaluate_policy(fitted.policy, venv, n_eval_episodes=2, warn=False, return_episode_rewards=True)
    env = input_affine.InputAffineEnv()
    own = [input_affine.run_policy(lambda o: fitted.policy.predict(o, deterministic=True)[0], env, 123)[0]]
    np.testing.assert_allclose(returns[0], own[0], rtol=1e-5)  # evaluate_policy's episode is the policy's episode


def test_predict_single_batched_deterministic(fitted) -> None:
    obs = np.array([[1.0, 0.0], [0.0, 1.0], [-0.5, 0.5]], dtype=np.float32)
    batch, state = fitted.policy.predict(obs, deterministic=True)
    single, _ = fitted.policy.predict(obs[0], deterministic=True)
    assert state is None and batch.shape == (3, 2) and single.shape == (2,)
    np.testing.assert_allclose(single, batch[0], rtol=1e-6)
    np.testing.assert_array_equal(batch, fitted.policy.predict(obs, deterministic=True)[0])
    low, high = fitted.action_space.low, fitted.action_space.high
    assert np.all(batch >= low) and np.all(batch <= high)
    # A stochastic reference (z ~ N(0, I)) gives different actions.
    samples = np.stack([fitted.policy.predict(obs, deterministic=False)[0] for _ in range(5)])
    assert np.ptp(samples, axis=0).max() > 0


def test_gain_can_be_changed_at_inference(fitted) -> None:
    obs = np.array([[1.2, 0.3]], dtype=np.float32)
    policy, before = fitted.policy, fitted.policy.gain
    try:
        a1 = policy.predict(obs, deterministic=True)[0]
        fitted.policy.gain = 10.0
        assert policy.gain == 10.0
        a10 = policy.predict(obs, deterministic=True)[0]
        assert not np.allclose(a1, a10)
        policy.gain = [1.0, 2.0]
        np.testing.assert_allclose(policy.gain, [1.0, 2.0])
        for bad in (0.0, -1.0, float("nan"), [1.0, 2.0, 3.0]):
            with pytest.raises(ValueError, match="K_n"):
                policy.gain = bad
    finally:
        policy.gain = before


def test_save_load_round_trip_is_exact(fitted, tmp_path) -> None:
    fitted.policy.gain = 1.0
    path = fitted.save(tmp_path / "model")
    assert path.endswith(".zip")
    loaded = RMBIL.load(path, device="cpu")
    obs = np.random.default_rng(0).normal(size=(16, 2)).astype(np.float32)
    np.testing.assert_array_equal(
        fitted.policy.predict(obs, deterministic=True)[0], loaded.policy.predict(obs, deterministic=True)[0]
    )
    assert loaded.policy.gain == 1.0 and loaded.config == fitted.config
    for name in ("dynamics", "controller", "generator", "obs_normalizer"):
        for (k, v), (_, w) in zip(
            getattr(fitted, name).state_dict().items(), getattr(loaded, name).state_dict().items(), strict=True
        ):
            assert torch.equal(v, w), (name, k)


def test_a_file_whose_preset_no_longer_exists_loads_its_own_configuration(fitted, tmp_path, monkeypatch) -> None:
    """Files saved with the preset ``"fast"``, removed when it became the default (issue #14), still load."""
    monkeypatch.setattr(fitted, "preset", "fast")
    loaded = RMBIL.load(fitted.save(tmp_path / "model"), device="cpu")
    assert loaded.config == fitted.config
    obs = np.random.default_rng(1).normal(size=(8, 2)).astype(np.float32)
    np.testing.assert_array_equal(
        fitted.policy.predict(obs, deterministic=True)[0], loaded.policy.predict(obs, deterministic=True)[0]
    )


def test_save_never_overwrites_unless_asked(fitted, tmp_path) -> None:
    target = tmp_path / "model.zip"
    target.write_bytes(b"user data")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        fitted.save(target)
    assert target.read_bytes() == b"user data"
    fitted.save(target, overwrite=True)
    assert zipfile.is_zipfile(target)


def test_loading_what_is_not_an_rmbil_model_raises(fitted, tmp_path) -> None:
    garbage = tmp_path / "garbage.zip"
    garbage.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a sb3_rmbil.RMBIL model"):
        RMBIL.load(garbage)
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("rmbil.json", json.dumps({"format": "something.else"}))
        z.writestr("state.pth", b"")
    with pytest.raises(ValueError, match="something.else"):
        RMBIL.load(other)
    with pytest.raises(FileNotFoundError):
        RMBIL.load(tmp_path / "missing.zip")


class _Boom:
    def __reduce__(self):
        return (print, ("this would have run code",))


def test_loading_refuses_pickled_objects(fitted, tmp_path) -> None:
    path = fitted.save(tmp_path / "model.zip")
    buffer = io.BytesIO()
    torch.save({"dynamics": _Boom()}, buffer)
    evil = tmp_path / "evil.zip"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(evil, "w") as dst:
        dst.writestr("rmbil.json", src.read("rmbil.json"))
        dst.writestr("state.pth", buffer.getvalue())
    with pytest.raises(ValueError, match="plain tensors"):
        RMBIL.load(evil)


def test_loading_weights_that_do_not_match_the_json_raises_value_error(fitted, tmp_path) -> None:
    path = fitted.save(tmp_path / "model.zip")
    edited = tmp_path / "edited.zip"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(edited, "w") as dst:
        meta = json.loads(src.read("rmbil.json"))
        meta["config"]["dynamics_hidden"] = [7]
        dst.writestr("rmbil.json", json.dumps(meta))
        dst.writestr("state.pth", src.read("state.pth"))
    with pytest.raises(ValueError, match="do not match the hyperparameters"):
        RMBIL.load(edited)


def test_losses_are_recorded_through_the_imitation_logger(demos, tmp_path) -> None:
    logger = imit_logger.configure(str(tmp_path), ["csv"])
    RMBIL(demos, custom_logger=logger, **FAST).learn(progress_bar=False)
    logger.close()
    header = (tmp_path / "progress.csv").read_text().splitlines()[0]
    for key in (
        "rmbil/dynamics_loss",
        "rmbil/controller_loss",
        "rmbil/robust_loss",
        "rmbil/generator_loss",
        "rmbil/implied_action_mse",
    ):
        assert key in header


def test_sigma_zero_is_mbil(demos) -> None:
    model = RMBIL(demos, **{**FAST, "sigma_x": 0.0}).learn(progress_bar=False)
    assert model.history[2].status == "skipped"


def test_divergence_stops_the_phase_and_keeps_the_last_good_weights(demos) -> None:
    model = RMBIL(demos, **{**FAST, "dynamics_epochs": 30, "dynamics_lr": 1e8, "max_grad_norm": None})
    with pytest.warns(RuntimeWarning, match="stopped the dynamics phase"):
        result = model.train_dynamics(progress_bar=False)
    assert result.status == "diverged"
    assert all(torch.isfinite(p).all() for p in model.dynamics.parameters())
    x = torch.zeros(1, 2)
    assert torch.isfinite(model.dynamics.rollout(x, torch.zeros(1, 3, 2), 1.0)).all()


# ---------------------------------------------------------------------------------------------- bad input
def _traj(n: int = 20, obs_dim: int = 2, act_dim: int = 2) -> types.Trajectory:
    rng = np.random.default_rng(0)
    return types.Trajectory(
        rng.normal(size=(n + 1, obs_dim)).astype(np.float32), rng.normal(size=(n, act_dim)).astype(np.float32), None, True
    )


def test_non_box_spaces_raise_type_error() -> None:
    with pytest.raises(TypeError, match="Box action space"):
        RMBIL([_traj()], observation_space=spaces.Box(-1, 1, (2,)), action_space=spaces.Discrete(3), **FAST)
    with pytest.raises(TypeError, match="Box observation space"):
        RMBIL(
            [_traj()],
            observation_space=spaces.Dict({"a": spaces.Box(-1, 1, (2,))}),
            action_space=spaces.Box(-1, 1, (2,)),
            **FAST,
        )


def test_dict_observations_and_transitions_raise_type_error() -> None:
    traj = _traj()
    dict_traj = types.Trajectory(types.DictObs({"a": traj.obs}), traj.acts, None, True)
    with pytest.raises(TypeError, match="Dict observations"):
        RMBIL([dict_traj], **FAST)
    with pytest.raises(TypeError, match="whole trajectories"):
        RMBIL(types.Transitions(traj.obs[:-1], traj.acts, np.array([{}] * 20), traj.obs[1:], np.zeros(20, bool)), **FAST)
    with pytest.raises(TypeError, match="not a single Trajectory"):
        RMBIL(traj, **FAST)


def test_too_short_trajectories_raise() -> None:
    with pytest.raises(ValueError, match="horizon tau=10 needs at least 11 states"):
        RMBIL([_traj(n=20), _traj(n=9)], **{**FAST, "horizon": 10})


def test_dimension_mismatch_raises() -> None:
    with pytest.raises(ValueError, match=r"expected \(T \+ 1, 3\)"):
        RMBIL([_traj()], observation_space=spaces.Box(-np.inf, np.inf, (3,)), action_space=spaces.Box(-5, 5, (2,)), **FAST)
    with pytest.raises(ValueError, match=r"expected \(T, 2\)"):
        RMBIL([_traj(), _traj(act_dim=3)], **FAST)


@pytest.mark.parametrize("where,value", [("obs", np.nan), ("acts", np.inf)])
def test_non_finite_demonstrations_raise(where: str, value: float) -> None:
    traj = _traj()
    getattr(traj, where)[3, 0] = value
    with pytest.raises(ValueError, match="NaN or inf"):
        RMBIL([traj], **FAST)


def test_unknown_names_and_bad_gain_raise() -> None:
    with pytest.raises(ValueError, match="Unknown preset .*valid names are"):
        RMBIL([_traj()], preset="huge")
    with pytest.raises(ValueError, match="valid names"):
        RMBIL([_traj()], **{**FAST, "solver": "rk5"})
    with pytest.raises(ValueError, match="K_n"):
        RMBIL([_traj()], **{**FAST, "gain": -0.1})
    with pytest.raises(TypeError, match="Unknown RMBIL hyperparameter"):
        RMBIL([_traj()], **{**FAST, "sigma": 0.1})
    with pytest.raises(ValueError, match="sample_period"):
        RMBIL([_traj()], sample_period=0.0, **FAST)


def test_demonstrations_outside_the_given_action_space_raise() -> None:
    with pytest.raises(ValueError, match="outside the given space"):
        RMBIL([_traj()], observation_space=spaces.Box(-np.inf, np.inf, (2,)), action_space=spaces.Box(-0.1, 0.1, (2,)), **FAST)


def test_policy_before_data_raises_clearly() -> None:
    with pytest.raises(RuntimeError, match="no networks yet"):
        _ = RMBIL(**FAST).policy
    model = RMBIL(observation_space=spaces.Box(-1, 1, (2,)), action_space=spaces.Box(-1, 1, (2,)), **FAST)
    with pytest.raises(RuntimeError, match="No demonstrations"):
        model.train_dynamics()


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


def test_rng_must_be_a_generator(demos) -> None:
    with pytest.raises(TypeError, match="np.random.default_rng"):
        RMBIL(demos, rng=0, **FAST)


def test_discrete_actions_are_refused_by_name() -> None:
    traj = types.Trajectory(obs=np.zeros((11, 2)), acts=np.zeros(10, dtype=np.int64), infos=None, terminal=True)
    with pytest.raises(TypeError, match="discrete actions are not supported"):
        RMBIL([traj], **FAST)


def test_predict_refuses_nan_observations(fitted) -> None:
    with pytest.raises(ValueError, match="NaN"):
        fitted.policy.predict(np.array([np.nan, 0.0], np.float32), deterministic=True)


@pytest.mark.parametrize("time_unit, same", [("sample", True), ("period", False)])
def test_time_unit_sample_gives_the_same_fit_in_seconds_samples_or_milliseconds(demos, time_unit, same) -> None:
    obs = np.concatenate([t.obs[:-1] for t in demos])[:40]
    actions = []
    for period in (0.05, None, 50.0):
        model = RMBIL(demos, rng=np.random.default_rng(0), sample_period=period, time_unit=time_unit, **FAST)
        actions.append(model.learn(progress_bar=False).policy.predict(obs, deterministic=True)[0])
    if same:
        np.testing.assert_array_equal(actions[0], actions[1])
        np.testing.assert_array_equal(actions[0], actions[2])
    else:
        assert not np.allclose(actions[0], actions[1])


def test_leaving_the_sample_period_out_warns_at_the_callers_line_with_period_time() -> None:
    with pytest.warns(SamplePeriodWarning, match="time_unit=") as record:
        RMBIL([_traj()], **FAST)
    assert {w.filename for w in record if w.category is SamplePeriodWarning} == {__file__}
    with warnings.catch_warnings():
        warnings.simplefilter("error", SamplePeriodWarning)
        RMBIL([_traj()], sample_period=1.0, **FAST)
        RMBIL([_traj()], time_unit="sample", **FAST)


def test_a_file_from_before_time_unit_loads_and_acts_the_same(tmp_path, demos, fitted) -> None:
    path = fitted.save(tmp_path / "m.zip")
    with zipfile.ZipFile(path) as archive:
        meta = json.loads(archive.read("rmbil.json"))
        state = torch.load(io.BytesIO(archive.read("state.pth")), weights_only=True)
    del meta["config"]["time_unit"]
    del state["dynamics"]["output_scale"]
    buffer = io.BytesIO()
    torch.save(state, buffer)
    old = tmp_path / "old.zip"
    with zipfile.ZipFile(old, "w") as archive:
        archive.writestr("rmbil.json", json.dumps(meta))
        archive.writestr("state.pth", buffer.getvalue())
    loaded = RMBIL.load(old, device="cpu")
    assert loaded.config.time_unit == "period"
    obs = np.concatenate([t.obs[:-1] for t in demos])[:20]
    np.testing.assert_array_equal(
        loaded.policy.predict(obs, deterministic=True)[0], fitted.policy.predict(obs, deterministic=True)[0]
    )
    x = torch.as_tensor(obs[:5], dtype=torch.float32)
    u = torch.zeros(5, loaded.action_space.shape[0])
    with torch.no_grad():
        assert torch.equal(loaded.dynamics.step(x, u, loaded.sample_period), fitted.dynamics.step(x, u, fitted.sample_period))
