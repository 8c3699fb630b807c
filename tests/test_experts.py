"""Tests of the shipped experts (:mod:`sb3_rmbil.experts`)."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.policies import BasePolicy

from sb3_rmbil import experts

SHIPPED = sorted(experts.EXPERTS)  # the TRPO experts (the zoo has its own tests)


def test_hopper_is_shipped() -> None:
    assert "Hopper-v4" in SHIPPED
    assert isinstance(experts.EXPERTS, dict)
    for env_id, path in experts.EXPERTS.items():
        assert path.is_file() and path.with_suffix(".json").is_file(), env_id
        assert path.stat().st_size < 1_000_000  # small files


def test_unknown_env_lists_shipped() -> None:
    with pytest.raises(ValueError, match="Hopper-v4"):
        experts.load("NoSuchEnv-v0")
    with pytest.raises(ValueError, match="shipped experts"):
        experts.metadata("Hopper-v3")


@pytest.mark.parametrize("env_id", SHIPPED)
def test_predict_shapes_and_signature(env_id: str) -> None:
    policy = experts.load(env_id)
    assert isinstance(policy, BasePolicy)
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    act_dim = env.action_space.shape[0]
    action, state = policy.predict(obs, state=None, episode_start=None, deterministic=True)
    assert state is None
    assert action.shape == (act_dim,) and action.dtype == np.float32
    batch = np.stack([obs, env.observation_space.sample()])
    actions, _ = policy.predict(batch, deterministic=True)
    assert actions.shape == (2, act_dim)
    np.testing.assert_allclose(actions[0], action, atol=1e-6)
    assert np.all(actions >= env.action_space.low) and np.all(actions <= env.action_space.high)
    mean, std = policy.distribution_params(obs)
    assert mean.shape == std.shape == (act_dim,) and np.all(std > 0)
    np.testing.assert_allclose(np.clip(mean, env.action_space.low, env.action_space.high), action, atol=1e-6)


@pytest.mark.parametrize("env_id", SHIPPED)
def test_vecnormalize_folded_in(env_id: str) -> None:
    """The policy normalises raw observations with the shipped VecNormalize statistics."""
    meta = experts.metadata(env_id)
    policy = experts.load(env_id)
    assert policy.obs_var.dtype == th.float64
    assert not th.allclose(policy.obs_mean, th.zeros_like(policy.obs_mean))  # real statistics, not identity
    assert policy.clip_obs == meta["clip_obs"] and policy.epsilon == meta["epsilon"]
    obs = np.random.default_rng(0).normal(size=(4, *policy.observation_space.shape)) * 3
    mean, var = policy.obs_mean.numpy(), policy.obs_var.numpy()
    normed = np.clip((obs - mean) / np.sqrt(var + policy.epsilon), -policy.clip_obs, policy.clip_obs)
    with th.no_grad():
        expected = policy.action_net(policy.policy_net(th.as_tensor(normed, dtype=th.float32))).numpy()
    np.testing.assert_allclose(policy.distribution_params(obs)[0], expected, atol=1e-6)


def _on_policy_obs(env_id: str, policy: experts.ExpertPolicy, n: int) -> np.ndarray:
    """Observations 30..30+n of a deterministic expert rollout (initial states saturate the actions)."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    out = []
    for t in range(30 + n):
        if t >= 30:
            out.append(obs)
        obs, *_ = env.step(policy.predict(obs, deterministic=True)[0])
    return np.stack(out)


@pytest.mark.parametrize("env_id", SHIPPED)
def test_stochastic_sampling_is_reproducible(env_id: str) -> None:
    policy = experts.load(env_id)
    obs = _on_policy_obs(env_id, policy, 3)
    a1 = policy.sample(obs, np.random.default_rng(1))
    a2 = policy.sample(obs, np.random.default_rng(1))
    a3 = policy.sample(obs, np.random.default_rng(2))
    np.testing.assert_array_equal(a1, a2)
    assert not np.allclose(a1, a3)
    t1 = policy.sample(obs, th.Generator().manual_seed(3))
    np.testing.assert_array_equal(t1, policy.sample(obs, th.Generator().manual_seed(3)))
    # SB3's predict with deterministic=False draws from the policy's torch generator.
    policy.set_generator(th.Generator().manual_seed(4))
    p1, _ = policy.predict(obs, deterministic=False)
    p2, _ = experts.load(env_id, generator=th.Generator().manual_seed(4)).predict(obs, deterministic=False)
    np.testing.assert_array_equal(p1, p2)
    det, _ = policy.predict(obs, deterministic=True)
    assert not np.allclose(p1, det)
    # Samples are centred on the mean: unclipped noise / std has about unit variance.
    mean, std = policy.distribution_params(obs[0])
    draws = policy.sample(np.repeat(obs[:1], 2000, axis=0), np.random.default_rng(5), clip=False)
    z = (draws - mean) / std
    assert np.all(np.abs(z.mean(axis=0)) < 0.1) and np.all(np.abs(z.std(axis=0) - 1) < 0.1)


@pytest.mark.parametrize("env_id", SHIPPED)
def test_metadata_has_training_info(env_id: str) -> None:
    meta = experts.metadata(env_id)
    assert meta["env_id"] == env_id
    assert meta["training"]["total_timesteps"] > 0
    assert meta["training"]["wall_clock_s"] > 0


class _Malicious:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # noqa: ANN204 - pickle protocol
        return (Path.touch, (self.marker,))


def test_loading_rejects_pickled_objects(tmp_path: Path) -> None:
    env_id = "Hopper-v4"
    weights, meta = experts.EXPERTS[env_id], experts.EXPERTS[env_id].with_suffix(".json")
    shutil.copy(meta, tmp_path / "evil.json")
    marker = tmp_path / "pwned"
    state = th.load(weights, weights_only=True)
    state["extra"] = _Malicious(marker)
    th.save(state, tmp_path / "evil.pt")
    with pytest.raises(pickle.UnpicklingError):
        experts.load_from_files(tmp_path / "evil.pt", tmp_path / "evil.json")
    assert not marker.exists()
    # The untampered copy loads fine (so the failure above is due to the pickled object).
    shutil.copy(weights, tmp_path / "good.pt")
    experts.load_from_files(tmp_path / "good.pt", tmp_path / "evil.json")


def test_metadata_json_is_plain() -> None:
    with open(experts.EXPERTS["Hopper-v4"].with_suffix(".json")) as f:
        meta = json.load(f)
    assert meta["format_version"] == experts.FORMAT_VERSION
    assert meta["observation_space"]["dtype"] == "float64"
