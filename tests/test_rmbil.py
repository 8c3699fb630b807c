"""The RMBIL trainer's API: imitation/SB3 fit, rollout, evaluate, save/load, and every bad-input case."""

from __future__ import annotations

import dataclasses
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

from sb3_rmbil import RMBIL, model_file
from sb3_rmbil.presets import CONFIG_FIELDS, SamplePeriodWarning, make_config
from tests import input_affine
from tests.harness_settings import FAST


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


def _phases(model: RMBIL) -> str:
    return json.dumps([dataclasses.asdict(r) for r in model.history])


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
    # The phases' results (what they did and cost) come back too; NaN losses compare equal through JSON.
    assert len(loaded.history) == 4 and _phases(loaded) == _phases(fitted)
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


def _rewrite_config(fitted: RMBIL, tmp_path, edit) -> str:
    """A copy of ``fitted``'s file as the default preset, its JSON configuration changed by ``edit``."""
    path = fitted.save(tmp_path / "m.zip", overwrite=True)
    with zipfile.ZipFile(path) as archive:
        meta = json.loads(archive.read("rmbil.json"))
        state = archive.read("state.pth")
    meta["preset"] = "default"
    edit(meta["config"])
    old = tmp_path / "old.zip"
    with zipfile.ZipFile(old, "w") as archive:
        archive.writestr("rmbil.json", json.dumps(meta))
        archive.writestr("state.pth", state)
    return str(old)


#: The hyperparameters of sb3_rmbil's first model files (commit 1203ff8), as they were named then.
_FIRST_FILE_FIELDS = frozenset(
    "dynamics_hidden dynamics_structure controller_hidden generator_hidden activation latent_dim solver rtol atol "
    "substeps adjoint horizon batch_size dynamics_lr controller_lr generator_lr lr_decay lr_decay_every "
    "dynamics_epochs controller_epochs robust_epochs generator_epochs dynamics_tol controller_tol robust_tol "
    "generator_tol sigma_x noise_mode noise_target gain kl_weight action_consistency max_windows_per_epoch "
    "max_grad_norm".split()
)


def test_every_field_newer_than_the_first_files_has_a_value_for_files_without_it() -> None:
    """A field added to RMBILConfig without an ``ADDED_FIELDS`` entry would load old files at the preset's present
    value, which may not be what they were trained with."""
    first = {model_file.RENAMED_FIELDS.get(k, k) for k in _FIRST_FILE_FIELDS}
    assert set(model_file.ADDED_FIELDS) == set(CONFIG_FIELDS) - first
    make_config("paper", **model_file.ADDED_FIELDS)  # every value is valid


@pytest.mark.parametrize("field", sorted(model_file.ADDED_FIELDS))
def test_a_default_file_from_before_a_field_loads_at_what_it_did_then(tmp_path, demos, fitted, field: str) -> None:
    """A file written before ``field`` existed loads with the field at :data:`ADDED_FIELDS`' value, not the default
    preset's present one (which, for ``generator_closed_loop_epochs``, ``generator_action_consistency`` and
    ``tol_unit``, differs), and acts exactly as the file's own fit."""
    old = _rewrite_config(fitted, tmp_path, lambda config: config.pop(field))
    loaded = RMBIL.load(old, device="cpu")
    assert getattr(loaded.config, field) == model_file.ADDED_FIELDS[field]
    obs = np.concatenate([t.obs[:-1] for t in demos])[:10]
    np.testing.assert_array_equal(
        loaded.policy.predict(obs, deterministic=True)[0], fitted.policy.predict(obs, deterministic=True)[0]
    )


def test_the_default_preset_differs_from_what_old_files_did_where_the_map_matters() -> None:
    """The cases the map exists for: without it these three would load switched on."""
    default = make_config("default")
    for field in ("generator_closed_loop_epochs", "generator_action_consistency", "tol_unit"):
        assert getattr(default, field) != model_file.ADDED_FIELDS[field], field


def test_a_renamed_field_loads_under_its_new_name(tmp_path, fitted) -> None:
    def rename(config):
        config["max_windows_per_epoch"] = config.pop("windows_per_epoch")

    assert RMBIL.load(_rewrite_config(fitted, tmp_path, rename), device="cpu").config == fitted.config


def test_a_file_with_a_field_this_version_does_not_know_names_the_file(tmp_path, fitted) -> None:
    old = _rewrite_config(fitted, tmp_path, lambda config: config.update(warp_drive=1))
    with pytest.raises(ValueError, match=r"old\.zip holds hyperparameters .*'warp_drive'.*newer version"):
        RMBIL.load(old, device="cpu")
