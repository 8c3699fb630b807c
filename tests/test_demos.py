"""Tests of the shipped demonstrations and reference returns (:mod:`sb3_rmbil.demos`)."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from imitation.data.types import TrajectoryWithRew

from sb3_rmbil import demos, experts

try:
    from benchmarks.experts import make_demos
except ImportError:  # plain `pytest` without the repo root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from benchmarks.experts import make_demos

SHIPPED = [env_id for env_id in demos.shipped_envs() if env_id in experts.EXPERTS]
ENV_KIND = [(env_id, kind) for env_id in SHIPPED for kind in demos.KINDS]


def test_hopper_is_shipped() -> None:
    assert "Hopper-v4" in SHIPPED
    assert set(demos.DEMOS["Hopper-v4"]) == set(demos.KINDS)


def test_data_folder_is_small() -> None:
    data_dir = Path(demos.__file__).parent / "data"
    total = sum(p.stat().st_size for p in data_dir.rglob("*") if p.is_file())
    assert total < 30 * 2**20


@pytest.mark.parametrize("env_id,kind", ENV_KIND)
def test_load_shapes_and_types(env_id: str, kind: str) -> None:
    env = gym.make(env_id)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    trajs = demos.load(env_id, kind=kind)
    assert len(trajs) == 10
    for traj in trajs:
        assert isinstance(traj, TrajectoryWithRew)
        assert traj.obs.shape == (1001, obs_dim) and traj.obs.dtype == np.float32
        assert traj.acts.shape == (1000, act_dim) and traj.acts.dtype == np.float32
        assert traj.rews.shape == (1000,) and traj.rews.dtype == np.float32
        assert traj.infos is None and traj.terminal is True
        assert np.all(traj.acts >= env.action_space.low) and np.all(traj.acts <= env.action_space.high)
    all_trajs = demos.load(env_id, n_episodes=None, kind=kind)
    assert len(all_trajs) == 50
    np.testing.assert_array_equal(all_trajs[3].obs, trajs[3].obs)


def test_default_kind_is_stochastic() -> None:
    default = demos.load("Hopper-v4", n_episodes=1)[0]
    np.testing.assert_array_equal(default.acts, demos.load("Hopper-v4", n_episodes=1, kind="stochastic")[0].acts)
    assert not np.allclose(default.acts, demos.load("Hopper-v4", n_episodes=1, kind="deterministic")[0].acts)


def test_errors() -> None:
    with pytest.raises(ValueError, match=r"only 50 shipped episodes for Hopper-v4.*n_episodes <= 50"):
        demos.load("Hopper-v4", n_episodes=51)
    with pytest.raises(ValueError, match=r"Unknown demonstration kind .*deterministic.*stochastic"):
        demos.load("Hopper-v4", kind="noisy")
    with pytest.raises(ValueError, match="Hopper-v4"):
        demos.load("NoSuchEnv-v0")
    with pytest.raises(ValueError, match="Hopper-v4"):
        demos.reference_returns("NoSuchEnv-v0")
    with pytest.raises(ValueError, match="honoured"):
        demos.normalize_return("Hopper-v4", 1.0, termination="sometimes")


@pytest.mark.parametrize("env_id,kind", ENV_KIND)
def test_npz_has_no_objects(env_id: str, kind: str) -> None:
    with np.load(demos.DEMOS[env_id][kind], allow_pickle=False) as data:
        assert set(data.files) == {"obs", "acts", "rews", "seeds"}
        assert all(data[k].dtype != object for k in data.files)
        assert data["seeds"].dtype == np.int64


@pytest.mark.parametrize("env_id", SHIPPED)
def test_expert_reproduces_deterministic_demo(env_id: str) -> None:
    policy = experts.load(env_id)
    traj = demos.load(env_id, n_episodes=1, kind="deterministic")[0]
    actions, _ = policy.predict(traj.obs[:100], deterministic=True)
    np.testing.assert_allclose(actions, traj.acts[:100], atol=1e-4)


@pytest.mark.parametrize("env_id", SHIPPED)
def test_stochastic_demo_is_near_expert_mean(env_id: str) -> None:
    policy = experts.load(env_id)
    traj = demos.load(env_id, n_episodes=1, kind="stochastic")[0]
    space = policy.action_space
    mean, std = policy.distribution_params(traj.obs[:100])
    clipped_mean = np.clip(mean, space.low, space.high)
    err = np.abs(traj.acts[:100] - clipped_mean)
    assert np.all(err <= 5 * std + 1e-4)
    assert np.mean(err) > 0.05 * np.mean(std)  # actually noisy, not the mean action


@pytest.mark.parametrize("env_id,kind", ENV_KIND)
def test_demos_follow_env_from_recorded_seeds(env_id: str, kind: str) -> None:
    """obs[0] is env.reset(seed) and replaying the recorded actions gives the recorded observations and rewards."""
    arrays = demos.load_arrays(env_id, kind)
    env = gym.make(env_id)
    obs, _ = env.reset(seed=int(arrays["seeds"][1]))
    np.testing.assert_array_equal(obs.astype(np.float32), arrays["obs"][1, 0])
    for t in range(50):
        obs, rew, terminated, _, _ = env.step(arrays["acts"][1, t])
        assert not terminated
        np.testing.assert_allclose(obs, arrays["obs"][1, t + 1], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(rew, arrays["rews"][1, t], rtol=1e-5, atol=1e-5)


#: Steps of a regenerated episode compared to a tolerance on a CPU whose float kernels are not those that made the
#: files (see below): far more than a changed seed, noise draw or expert needs to show, and fewer than the ~12 that
#: HalfCheetah takes to amplify a last-bit difference past 1e-6.
CROSS_CPU_STEPS = 10


@pytest.mark.parametrize("env_id,kind", [(env_id, kind) for env_id in demos.shipped_envs() for kind in demos.KINDS])
def test_first_episodes_regenerate(env_id: str, kind: str) -> None:
    """Every shipped env: the TRPO experts', the zoo's and the goal tasks' (``DictObs``, one array per key).

    Bit for bit, with the expert's success, on a CPU with the float kernels of the one that made the files. On
    another (e.g. an AMD EPYC against the files' machine), torch's and numpy's kernels can differ in the last bit of an
    expert's action, and the MuJoCo envs amplify that step by step, so the episode is then compared over its first
    :data:`CROSS_CPU_STEPS` steps to 1e-5 only. Its length and outcome are not compared there: a walker's 1000 steps
    are chaotic, and on one AVX-512 EPYC Walker2d's first stochastic episode parts from the file by 1e-3 at step 201
    and falls at step 889. The whole episode's actions are checked under teacher forcing (the test below).
    """
    first = demos.load(env_id, 1, kind=kind)[0]
    seed = int(demos.load_arrays(env_id, kind)["seeds"][0])
    obs, acts, rews, success = make_demos.rollout_episode(gym.make(env_id), experts.load(env_id), seed, kind)
    pairs = [(obs[key], first.obs.get(key)) for key in obs] if isinstance(obs, dict) else [(obs, first.obs)]
    if isinstance(obs, dict):
        assert set(obs) == set(first.obs.keys())
    pairs += [(acts, first.acts), (rews, first.rews)]
    if all(np.array_equal(new, shipped) for new, shipped in pairs):
        assert success
        return
    assert min(len(acts), len(first.acts)) >= CROSS_CPU_STEPS
    for new, shipped in pairs:
        np.testing.assert_allclose(new[:CROSS_CPU_STEPS], shipped[:CROSS_CPU_STEPS], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("env_id,kind", [(env_id, kind) for env_id in demos.shipped_envs() for kind in demos.KINDS])
def test_whole_first_episode_is_the_experts_under_teacher_forcing(env_id: str, kind: str) -> None:
    """Every action of a shipped episode is the expert's on the shipped observation, with the episode's noise draws.

    The regenerator's noise comes from ``default_rng(seed)``, drawn in step order, so feeding its action rule
    (``make_demos.expert_action``) the shipped observations (not its own, which drift apart on another CPU, see
    above) must give back every shipped action to round-off, over the whole episode: what the first-steps comparison
    cannot check on such a CPU.
    """
    first = demos.load(env_id, 1, kind=kind)[0]
    seed = int(demos.load_arrays(env_id, kind)["seeds"][0])
    policy, space = experts.load(env_id), gym.make(env_id).action_space
    rng = np.random.default_rng(seed)
    is_dict = not isinstance(first.obs, np.ndarray)
    actions = []
    for t in range(len(first.acts)):
        obs = {key: first.obs.get(key)[t] for key in first.obs.keys()} if is_dict else first.obs[t]
        actions.append(make_demos.expert_action(policy, obs, rng, kind, space))
    np.testing.assert_allclose(np.asarray(actions), first.acts, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("env_id", SHIPPED)
def test_reference_consistent_with_demos(env_id: str) -> None:
    ref = demos.reference_returns(env_id)
    assert ref["env_id"] == env_id and ref["n_episodes"] == 50
    returns = ref["returns"]
    for term in ("terminate", "ignore_termination"):
        for name in ("expert", "random"):
            stats = returns[name][term]
            assert stats["min"] <= stats["mean"] <= stats["max"] and stats["n"] == 50
        assert returns["random"][term]["mean"] < returns["expert"][term]["mean"]
        # (not vs the expert's min: the HalfCheetah expert flips onto its back in ~2% of episodes)
        assert returns["random"][term]["max"] < 0.5 * returns["expert"][term]["mean"]
    for kind in demos.KINDS:
        arrays = demos.load_arrays(env_id, kind)
        info = ref["demos"][kind]
        assert arrays["rews"].shape[1] == 1000 and len(arrays["seeds"]) == 50
        assert info["seeds"] == arrays["seeds"].tolist()
        assert not set(info["rejected_seeds"]) & set(info["seeds"])
        assert sorted(info["seeds"] + info["rejected_seeds"]) == list(range(50 + info["n_rejected"]))
        np.testing.assert_allclose(info["returns"]["mean"], arrays["rews"].astype(np.float64).sum(axis=1).mean())
    det_mean = ref["demos"]["deterministic"]["returns"]["mean"]
    expert = returns["expert"]["terminate"]
    assert expert["min"] <= det_mean <= expert["max"]
    assert ref["expert"]["total_timesteps"] > 0


@pytest.mark.parametrize("env_id", SHIPPED)
def test_normalize_return(env_id: str) -> None:
    ref = demos.reference_returns(env_id)["returns"]
    for termination, key in (("honoured", "terminate"), ("ignored", "ignore_termination")):
        assert demos.normalize_return(env_id, ref["expert"][key]["mean"], termination) == pytest.approx(1.0)
        assert demos.normalize_return(env_id, ref["random"][key]["mean"], termination) == pytest.approx(0.0)
    arr = demos.normalize_return(env_id, np.array([ref["random"]["terminate"]["mean"], ref["expert"]["terminate"]["mean"]]))
    np.testing.assert_allclose(arr, [0.0, 1.0])


@pytest.mark.expensive
@pytest.mark.parametrize("env_id", SHIPPED)
def test_make_demos_check_passes(env_id: str) -> None:
    """Full bit-for-bit regeneration (about a minute per env)."""
    assert make_demos.main(["--env", env_id, "--check"]) == 0
