"""RMBILEnsemble: members are plain RMBIL fits, the policy averages their clipped actions, save/load and resume."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
import torch
from imitation.data import types
from imitation.util import logger as imit_logger
from stable_baselines3.common.policies import BasePolicy

from sb3_rmbil import RMBIL, RMBILEnsemble
from sb3_rmbil.presets import SamplePeriodWarning
from tests import input_affine
from tests.harness_settings import FAST


@pytest.fixture(scope="module")
def demos() -> list[types.Trajectory]:
    return input_affine.demonstrations(n_episodes=2, seed=3)


@pytest.fixture(scope="module")
def spaces():
    env = input_affine.InputAffineEnv()
    return dict(observation_space=env.observation_space, action_space=env.action_space)


@pytest.fixture(scope="module")
def fitted(demos, spaces) -> RMBILEnsemble:
    torch.set_num_threads(1)
    return RMBILEnsemble(demos, n_members=2, seeds=[0, 7], **spaces, **FAST).learn(progress_bar=False)


def _obs(demos) -> np.ndarray:
    return np.concatenate([t.obs[:-1] for t in demos])[:50]


def test_a_member_is_the_plain_fit_of_its_seed(demos, spaces, fitted) -> None:
    single = RMBIL(demos, rng=np.random.default_rng(7), **spaces, **FAST).learn(progress_bar=False)
    obs = _obs(demos)
    np.testing.assert_array_equal(
        fitted.members[1].policy.predict(obs, deterministic=True)[0], single.policy.predict(obs, deterministic=True)[0]
    )
    assert not np.allclose(
        fitted.members[0].policy.predict(obs, deterministic=True)[0], single.policy.predict(obs, deterministic=True)[0]
    )


def test_a_missing_sample_period_warns_once_at_the_callers_line(demos, spaces) -> None:
    with pytest.warns(SamplePeriodWarning) as record:
        RMBILEnsemble(demos, n_members=3, seeds=[0, 1, 2], **spaces, **FAST)
    assert [w.filename for w in record if w.category is SamplePeriodWarning] == [__file__]
    with warnings.catch_warnings():
        warnings.simplefilter("error", SamplePeriodWarning)
        RMBILEnsemble(demos, n_members=2, seeds=[0, 1], time_unit="sample", **spaces, **FAST)
        RMBILEnsemble(demos, n_members=2, seeds=[0, 1], sample_period=0.05, **spaces, **FAST)


def test_policy_is_the_mean_of_the_clipped_member_actions(demos, fitted) -> None:
    policy = fitted.policy
    assert isinstance(policy, BasePolicy)
    obs = _obs(demos)
    low, high = policy.action_space.low, policy.action_space.high
    with torch.no_grad():
        raw = [m.policy._predict(torch.as_tensor(obs), deterministic=True).numpy() for m in fitted.members]
    expected = np.mean([np.clip(a, low, high) for a in raw], axis=0)
    np.testing.assert_allclose(policy.predict(obs, deterministic=True)[0], expected, rtol=1e-5, atol=1e-6)
    # A member far outside the box must be clipped before the mean, not after it.
    with torch.no_grad():
        far = {k: v.clone() for k, v in fitted.members[0].act_normalizer.state_dict().items()}
        fitted.members[0].act_normalizer.load_state_dict({**far, "mean": far["mean"] + 1e3})
    try:
        big = policy.predict(obs, deterministic=True)[0]
        np.testing.assert_allclose(big, (np.clip(raw[1], low, high) + high) / 2, rtol=1e-5, atol=1e-5)
    finally:
        fitted.members[0].act_normalizer.load_state_dict(far)


def test_gain_is_set_on_every_member(fitted) -> None:
    policy = fitted.policy
    try:
        policy.gain = 3.0
        assert [m.gain for m in policy.members] == [3.0, 3.0] and policy.gain == 3.0
    finally:
        policy.gain = fitted.config.gain


def test_trajectory_loop_keeps_one_reference_per_member(fitted, demos) -> None:
    policy = fitted.policy
    obs = np.stack([t.obs[1] for t in demos]).astype(np.float32)
    error_actions, _ = policy.predict(obs, deterministic=True)
    try:
        policy.outer_loop = "trajectory"
        assert [m.outer_loop for m in policy.members] == ["trajectory"] * 2 and policy.carries_state
        actions, state = policy.predict(obs, deterministic=True)
        np.testing.assert_allclose(actions, error_actions, atol=1e-6)
        assert len(state) == 2 and all(s.shape == obs.shape for s in state)
        for m, member in enumerate(policy.members):
            np.testing.assert_allclose(state[m], member.reference(torch.as_tensor(obs)).detach().numpy(), atol=1e-6)
        with pytest.raises(ValueError, match="one reference per member"):
            policy.predict(obs, state=state[:1], deterministic=True)
        policy.position_dims = [0]
        policy.outer_loop = "kinematic"
        assert [m.position_dims for m in policy.members] == [(0,)] * 2 and policy.position_dims == (0,)
        assert [m.outer_loop for m in policy.members] == ["kinematic"] * 2 and policy.carries_state
    finally:
        policy.outer_loop = "error"
        policy.position_dims = None


def test_save_load_round_trip_and_no_overwrite(tmp_path, demos, fitted) -> None:
    path = fitted.save(tmp_path / "ens")
    loaded = RMBILEnsemble.load(path, device="cpu")
    obs = _obs(demos)
    np.testing.assert_array_equal(
        loaded.policy.predict(obs, deterministic=True)[0], fitted.policy.predict(obs, deterministic=True)[0]
    )
    assert loaded.seeds == [0, 7] and loaded.sample_period == fitted.sample_period
    for m, seed in enumerate(loaded.seeds):  # each member's generator: as RMBIL.load(..., rng=default_rng(its seed))
        alone = RMBIL.load(fitted.members[m].save(tmp_path / f"member{m}.zip"), rng=np.random.default_rng(seed))
        assert loaded.members[m].rng.bit_generator.state == alone.rng.bit_generator.state
    with pytest.raises(FileExistsError):
        fitted.save(path)
    with pytest.raises(ValueError, match="not a sb3_rmbil.RMBILEnsemble"):
        RMBILEnsemble.load(fitted.members[0].save(tmp_path / "single.zip"))


def test_checkpoint_dir_saves_each_member_and_resumes(tmp_path, demos, spaces) -> None:
    first = RMBILEnsemble(demos, n_members=2, seeds=[0, 7], **spaces, **FAST).learn(
        progress_bar=False, checkpoint_dir=tmp_path
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["member0_seed0.zip", "member1_seed7.zip"]
    (tmp_path / "member1_seed7.zip").unlink()
    logger = imit_logger.configure(format_strs=[])
    resumed = RMBILEnsemble(demos, n_members=2, seeds=[0, 7], custom_logger=logger, **spaces, **FAST)
    resumed.learn(progress_bar=False, checkpoint_dir=tmp_path)
    # Member 0 was loaded, with the phases it ran when trained; member 1 was trained again.
    phases = [[dataclasses.asdict(r) for r in m.history] for m in (first.members[0], resumed.members[0])]
    assert json.dumps(phases[0]) == json.dumps(phases[1]) and len(resumed.members[1].history) == 4
    assert resumed.resumed == [0]
    obs = _obs(demos)
    np.testing.assert_array_equal(
        resumed.policy.predict(obs, deterministic=True)[0], first.policy.predict(obs, deterministic=True)[0]
    )
    other = RMBILEnsemble(demos, n_members=2, seeds=[0, 7], **spaces, **{**FAST, "sigma_x": 0.2})
    with pytest.raises(ValueError, match="another configuration"):
        other.learn(progress_bar=False, checkpoint_dir=tmp_path)


def test_from_parts_shares_each_members_neural_ode(demos, fitted) -> None:
    mbil = RMBILEnsemble.from_parts(demos, dynamics_from=fitted, **{**FAST, "sigma_x": 0.0})
    assert mbil.seeds == fitted.seeds
    for donor, member in zip(fitted.members, mbil.members, strict=True):
        for a, b in zip(donor.dynamics.parameters(), member.dynamics.parameters(), strict=True):
            assert torch.equal(a, b)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(n_members=0), ValueError, "n_members must be >= 1"),
        (dict(n_members=2.0), TypeError, "n_members must be an integer"),
        (dict(n_members=2, seeds=[1]), ValueError, "1 seeds for n_members=2"),
        (dict(n_members=2, seeds=[1, 1]), ValueError, "seeds repeat"),
        (dict(n_members=1, seeds=[-1]), TypeError, "non-negative integers"),
        (dict(rng=0), TypeError, "numpy.random.Generator"),
    ],
)
def test_bad_arguments_fail_before_training(demos, kwargs, error, match) -> None:
    with pytest.raises(error, match=match):
        RMBILEnsemble(demos, **kwargs, **FAST)


def test_seeds_from_rng_are_reproducible(demos) -> None:
    a = RMBILEnsemble(demos, n_members=3, rng=np.random.default_rng(5), **FAST)
    b = RMBILEnsemble(demos, n_members=3, rng=np.random.default_rng(5), **FAST)
    assert a.seeds == b.seeds and len(set(a.seeds)) == 3


def test_an_mbil_ensemble_member_is_the_plain_from_parts_fit(demos, fitted) -> None:
    overrides = {**FAST, "sigma_x": 0.0}
    ensemble = RMBILEnsemble.from_parts(demos, dynamics_from=fitted, **overrides).learn(progress_bar=False)
    alone = RMBIL.from_parts(demos, dynamics_from=fitted.members[1], rng=np.random.default_rng(7), **overrides)
    alone.learn(progress_bar=False)
    obs = _obs(demos)
    np.testing.assert_array_equal(
        ensemble.members[1].policy.predict(obs, deterministic=True)[0], alone.policy.predict(obs, deterministic=True)[0]
    )
