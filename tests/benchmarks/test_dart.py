"""DART (``benchmarks/methods/dart.py``): the noise estimate, the held-out split, labelled rollouts, the loop end to
end, and the resume of an interrupted fit from its finished rounds and members."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from imitation.data.wrappers import RolloutInfoWrapper
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import DummyVecEnv

from benchmarks import methods as M
from benchmarks.harness import cells
from benchmarks.methods import dart
from sb3_rmbil import experts
from tests.harness_settings import harness_config


def test_dart_noise_is_the_covariance_of_the_learner_error() -> None:
    rng = np.random.default_rng(0)
    true_cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, -0.02], [0.0, -0.02, 0.01]])
    expert = rng.uniform(-1, 1, size=(200_000, 3))
    learner = expert + rng.multivariate_normal(np.zeros(3), true_cov, size=len(expert))
    cov = dart.estimate_noise_covariance(learner, expert)
    np.testing.assert_allclose(cov, true_cov, atol=2e-3)
    np.testing.assert_allclose(dart.estimate_noise_covariance(learner, expert, scale=2.0), 2 * cov)
    # An uncentred second moment: a biased learner's noise includes its bias (DART's estimate, not a covariance).
    biased = expert + 0.3
    np.testing.assert_allclose(dart.estimate_noise_covariance(biased, expert), np.full((3, 3), 0.09), atol=1e-12)
    factor = dart.covariance_factor(cov)
    np.testing.assert_allclose(factor @ factor.T, cov, atol=1e-12)


def test_dart_noise_of_a_perfect_learner_is_zero() -> None:
    actions = np.random.default_rng(1).normal(size=(100, 2))
    np.testing.assert_array_equal(dart.estimate_noise_covariance(actions, actions), np.zeros((2, 2)))
    with pytest.raises(ValueError):
        dart.estimate_noise_covariance(actions, actions[:, :1])


def test_dart_heldout_split() -> None:
    from imitation.data import types

    traj = types.Trajectory(obs=np.arange(11.0)[:, None], acts=np.arange(10.0)[:, None], infos=None, terminal=True)
    train, obs, acts = dart.split_heldout([traj], 0.2)
    assert len(train[0].acts) == 8 and obs[:, 0].tolist() == [8.0, 9.0] and acts[:, 0].tolist() == [8.0, 9.0]
    train, obs, _ = dart.split_heldout([traj] * 5, 0.2)
    assert len(train) == 4 and len(obs) == 10


def test_dart_heldout_split_keeps_dict_observations() -> None:
    from imitation.data import types

    obs = types.DictObs({"observation": np.arange(22.0).reshape(11, 2), "desired_goal": np.zeros((11, 1))})
    traj = types.Trajectory(obs=obs, acts=np.arange(10.0)[:, None], infos=None, terminal=True)
    train, held, acts = dart.split_heldout([traj], 0.2)
    assert isinstance(held, types.DictObs) and held.get("observation")[:, 0].tolist() == [16.0, 18.0]
    assert held.get("observation").dtype == np.float32 and len(train[0].acts) == 8
    _, held, _ = dart.split_heldout([traj] * 5, 0.2)
    assert len(held) == 10


@pytest.mark.parametrize("env_id", ["Hopper-v4", "FetchReach-v2"])
def test_dart_rollouts_are_labelled_with_clean_expert_actions(env_id: str) -> None:
    """Flat observations, and a goal task's Dict ones (the labels are aligned through DictObs)."""
    import gymnasium as gym
    from imitation.data import types
    from imitation.data.wrappers import RolloutInfoWrapper
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_rmbil import experts

    expert = experts.load(env_id)
    venv = DummyVecEnv([lambda: RolloutInfoWrapper(gym.make(env_id, max_episode_steps=30))])
    venv.seed(0)
    act_dim = venv.action_space.shape[0]
    cov = np.eye(act_dim) * 0.01
    trajs, queries, steps, _ = dart.collect_noisy(expert, cov, venv, 2, np.random.default_rng(0))
    assert len(trajs) == 2 and steps == sum(len(t.acts) for t in trajs) == 60 and queries == steps
    for t in trajs:
        assert isinstance(t.obs, types.DictObs) == (env_id == "FetchReach-v2")
        np.testing.assert_allclose(t.acts, dart.expert_actions(expert, t.obs[:-1]), atol=1e-5)


class _OffsetExpert(BasePolicy):
    """The expert's clean action plus a fixed offset: a learner whose error, hence DART's noise, is known."""

    def __init__(self, expert: BasePolicy, offset: float) -> None:
        super().__init__(expert.observation_space, expert.action_space)
        self.expert, self.offset = expert, offset

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self.expert._predict(observation, True) + self.offset

    def predict(self, observation, state=None, episode_start=None, deterministic=False):  # noqa: ANN001, ANN201
        """Unclipped, so the offset is exactly the error."""
        return self.expert.predict(observation, deterministic=True)[0] + self.offset, state


def test_dart_loop_estimates_each_round_on_data_the_learner_did_not_see() -> None:
    expert = experts.load("Hopper-v4")
    demos = cells.load_demos("Hopper-v4", [0, 1, 2, 3, 4], "stochastic", 40)
    fitted_on: list[int] = []

    def fit_policy(trajs, round_index: int) -> BasePolicy:
        fitted_on.append(sum(len(t.acts) for t in trajs))
        return _OffsetExpert(expert, 0.1 * (round_index + 1))

    def make_venv(seed: int) -> DummyVecEnv:
        venv = DummyVecEnv([lambda: RolloutInfoWrapper(gym.make("Hopper-v4", max_episode_steps=25))])
        venv.seed(seed)
        return venv

    result = dart.run_dart(demos, expert, fit_policy, make_venv, rounds=2, episodes_per_round=2, rng=np.random.default_rng(0))
    # Round k's noise is the error of round k's learner on held-out data: offset 0.1 (k = 0) and 0.2 (k = 1) per joint.
    np.testing.assert_allclose(result.rounds[0]["noise_std"], [0.1] * 3, atol=1e-5)
    np.testing.assert_allclose(result.rounds[1]["noise_std"], [0.2] * 3, atol=1e-5)
    steps = [r["steps"] for r in result.rounds]
    # Round 0 fits without the held-out demonstration (4 of 5 x 40 steps), round 1 on all demonstrations (the
    # round-0 rollouts are its held-out batch), the final fit on everything.
    assert fitted_on == [160, 200, 200 + sum(steps)] and result.n_transitions == 200 + sum(steps)
    assert result.env_steps == sum(steps)
    assert result.expert_queries == 40 + sum(steps)  # the held-out demonstration's states, then one per visited state


def _hopper_venv(seed: int, steps: int = 25) -> DummyVecEnv:
    venv = DummyVecEnv([lambda: RolloutInfoWrapper(gym.make("Hopper-v4", max_episode_steps=steps))])
    venv.seed(seed)
    return venv


def test_dart_resumes_an_interrupted_fit_to_the_same_result(tmp_path: Path) -> None:
    expert = experts.load("Hopper-v4")
    demos = cells.load_demos("Hopper-v4", [0, 1, 2, 3, 4], "stochastic", 40)
    fitted: list[tuple[int, list]] = []
    interrupt_at = [1]

    def fit_policy(trajs, round_index: int) -> BasePolicy:
        if round_index in interrupt_at:
            interrupt_at.clear()
            raise KeyboardInterrupt
        fitted.append((round_index, list(trajs)))
        return _OffsetExpert(expert, 0.1 * (round_index + 1))

    def run(folder: Path | None, **kwargs) -> dart.DARTResult:  # noqa: ANN003
        args = dict(rounds=2, episodes_per_round=2, rng=np.random.default_rng(0), checkpoint_dir=folder)
        return dart.run_dart(demos, expert, fit_policy, _hopper_venv, **{**args, **kwargs})

    with pytest.raises(KeyboardInterrupt):
        run(tmp_path)  # round 0 finished, round 1's fit interrupted
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dart_round0.json", "dart_round0.npz"]
    fitted.clear()
    resumed = run(tmp_path)
    resumed_fits = list(fitted)
    fitted.clear()
    whole = run(None)
    assert [k for k, _ in resumed_fits] == [1, 2] and resumed.resumed_rounds == [0]  # round 0's fit not repeated
    assert [k for k, _ in fitted] == [0, 1, 2] and whole.resumed_rounds == []
    # The same data at every fit, to the byte, and the same counts and noise.
    for (_, mine), (_, theirs) in zip(resumed_fits, fitted[1:], strict=True):
        assert len(mine) == len(theirs)
        for a, b in zip(mine, theirs, strict=True):
            np.testing.assert_array_equal(a.obs, b.obs)
            np.testing.assert_array_equal(a.acts, b.acts)
            assert a.obs.dtype == b.obs.dtype and a.terminal == b.terminal
    strip = [{k: v for k, v in r.items() if k != "seconds"} for r in whole.rounds]
    assert [{k: v for k, v in r.items() if k != "seconds"} for r in resumed.rounds] == strip
    assert (resumed.env_steps, resumed.expert_queries, resumed.n_transitions) == (
        whole.env_steps,
        whole.expert_queries,
        whole.n_transitions,
    )
    with pytest.raises(ValueError, match="holds a DART round of another fit"):
        run(tmp_path, noise_scale=2.0)


def test_saved_trajectories_keep_their_dtypes_and_dict_observations(tmp_path: Path) -> None:
    from imitation.data import types

    flat = types.Trajectory(obs=np.arange(6, dtype=np.float32).reshape(3, 2), acts=np.ones((2, 1)), infos=None, terminal=True)
    goal = types.DictObs({"observation": np.zeros((3, 4), np.float32), "desired_goal": np.ones((3, 2))})
    keyed = types.Trajectory(obs=goal, acts=np.zeros((2, 1), np.float32), infos=None, terminal=False)
    dart.save_trajectories(tmp_path / "t.npz", [flat, keyed])
    back = dart.load_trajectories(tmp_path / "t.npz")
    assert [t.terminal for t in back] == [True, False]
    assert back[0].obs.dtype == np.float32 and back[0].acts.dtype == np.float64
    np.testing.assert_array_equal(back[0].obs, flat.obs)
    assert isinstance(back[1].obs, types.DictObs) and set(back[1].obs.keys()) == {"observation", "desired_goal"}
    assert back[1].obs.get("desired_goal").dtype == np.float64
    np.testing.assert_array_equal(back[1].obs.get("observation"), goal.get("observation"))


def test_dart_learner_resumes_from_its_work_dir_and_counts_the_resumed_cost(tmp_path: Path) -> None:
    demos = cells.load_demos("Hopper-v4", [0, 1, 2], "stochastic", 40)
    settings = dict(rounds=1, episodes_per_round=1, max_episode_steps=30, n_epochs=2, n_members=2, log_interval=10_000)
    first = M.make_learner("dart", **settings)
    first.work_dir = tmp_path / "work"
    info = first.fit(demos, "Hopper-v4", 0, progress_bar=False)
    assert "resumed_rounds" not in info and "own_fit_seconds" not in info
    again = M.make_learner("dart", **settings)
    again.work_dir = first.work_dir
    resumed = again.fit(demos, "Hopper-v4", 0, progress_bar=False)
    assert resumed["resumed_rounds"] == [0] and resumed["resumed_members"] == [0, 1]
    assert resumed["fit_seconds"] == pytest.approx(resumed["own_fit_seconds"] + resumed["resumed_seconds"])
    for key in ("env_steps", "expert_queries", "gradient_steps", "final_transitions"):
        assert resumed[key] == info[key], key
    obs = np.asarray(demos[0].obs[:9], dtype=np.float32)
    np.testing.assert_array_equal(again.policy.predict(obs)[0], first.policy.predict(obs)[0])


def test_an_interrupted_dart_cell_keeps_its_finished_rounds_and_resumes_from_them(tmp_path: Path, monkeypatch) -> None:
    settings = {"dart": dict(rounds=2, episodes_per_round=1, max_episode_steps=20, n_batches=5, log_interval=1)}
    config = harness_config(tmp_path / "run", method_settings=settings)
    final = cells.fit_dir(config, "Hopper-v4", "dart", 1, 0)
    work = final.with_name(f".{final.name}.work")
    collect, calls = dart.collect_noisy, []

    def interrupted(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return collect(*args, **kwargs)

    monkeypatch.setattr(dart, "collect_noisy", interrupted)
    with pytest.raises(KeyboardInterrupt):
        cells.ensure_fit(config, "Hopper-v4", "dart", 1, 0)
    assert not final.exists() and {"dart_round0.json", "dart_round0.npz"} <= {p.name for p in work.iterdir()}
    monkeypatch.setattr(dart, "collect_noisy", collect)
    _, info = cells.ensure_fit(config, "Hopper-v4", "dart", 1, 0)
    assert info["resumed_rounds"] == [0] and info["resumed_members"] == [] and len(info["dart_rounds"]) == 2
    assert info["env_steps"] == sum(r["steps"] for r in info["dart_rounds"])
    assert (final / "fit.json").is_file() and not work.exists()
