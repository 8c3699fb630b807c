"""Minari datasets: the shipped demonstrations round-trip exactly, nothing is overwritten, RMBIL trains from one."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from sb3_rmbil import RMBIL, demos

pytest.importorskip("minari")


@pytest.fixture(autouse=True)
def _datasets_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))


def test_round_trip_is_exact() -> None:
    trajs = demos.load("Hopper-v4", 3)
    demos.to_minari(trajs, "Hopper-v4", "hopper-roundtrip-v0")
    back = demos.from_minari("hopper-roundtrip-v0")
    assert len(back) == len(trajs)
    for a, b in zip(trajs, back, strict=True):
        for field in ("obs", "acts", "rews"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
            assert getattr(a, field).dtype == getattr(b, field).dtype
        assert a.terminal == b.terminal


def test_an_existing_dataset_is_never_overwritten() -> None:
    demos.to_minari(demos.load("Hopper-v4", 1), "Hopper-v4", "hopper-once-v0")
    with pytest.raises(FileExistsError, match="never overwritten"):
        demos.to_minari(demos.load("Hopper-v4", 2), "Hopper-v4", "hopper-once-v0")
    assert len(demos.from_minari("hopper-once-v0")) == 1


def test_rmbil_trains_from_a_minari_dataset() -> None:
    demos.to_minari(demos.load("Hopper-v4", 2), "Hopper-v4", "hopper-train-v0")
    epochs = dict(dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1)
    model = RMBIL(demos.from_minari("hopper-train-v0"), preset="tiny", **epochs).learn(progress_bar=False)
    assert model.policy.predict(np.zeros(11, np.float32), deterministic=True)[0].shape == (3,)


class _DictPoint(gym.Env):
    """A goal-conditioned point with gymnasium-robotics' observation keys (no MuJoCo needed)."""

    observation_space = gym.spaces.Dict(
        {k: gym.spaces.Box(-10, 10, (2,), np.float64) for k in ("observation", "achieved_goal", "desired_goal")}
    )
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)


def test_dict_observations_round_trip() -> None:
    from imitation.data import types

    gym.register("sb3_rmbil_test/DictPoint-v0", entry_point=_DictPoint, max_episode_steps=5)
    rng = np.random.default_rng(0)
    obs = types.DictObs({k: rng.normal(size=(6, 2)) for k in ("observation", "achieved_goal", "desired_goal")})
    traj = types.TrajectoryWithRew(
        obs=obs, acts=rng.uniform(-1, 1, (5, 2)).astype(np.float32), infos=None, terminal=False, rews=rng.normal(size=5)
    )
    demos.to_minari([traj], "sb3_rmbil_test/DictPoint-v0", "dictpoint-roundtrip-v0")
    (back,) = demos.from_minari("dictpoint-roundtrip-v0")
    assert isinstance(back.obs, types.DictObs) and back.terminal is False
    for key in ("observation", "achieved_goal", "desired_goal"):
        np.testing.assert_array_equal(back.obs.get(key), obs.get(key))
    np.testing.assert_array_equal(back.acts, traj.acts)
    np.testing.assert_array_equal(back.rews, traj.rews)
