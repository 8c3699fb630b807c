"""Tests of :mod:`sb3_rmbil.dataset`: the offline identifiability check :func:`action_excitation` and its warning, and
the spread of one demonstrated step (:func:`normalized_step_std`)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from imitation.data import types

from sb3_rmbil import RMBIL, UnidentifiableActionWarning, demos
from sb3_rmbil.dataset import EXCITATION_WARNING, action_excitation, normalized_step_std, phase_windows
from sb3_rmbil.normalization import Normalizer


def _trajs(noise_std: float, n: int = 20, steps: int = 200, seed: int = 0) -> list[types.Trajectory]:
    """A 3-state random walk with the smooth action ``sin(x0) + x1 x2`` plus Gaussian noise of ``noise_std``."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x = np.cumsum(0.1 * rng.standard_normal((steps + 1, 3)), axis=0)
        u = (np.sin(x[:-1, :1]) + x[:-1, 1:2] * x[:-1, 2:3]) + noise_std * rng.standard_normal((steps, 1))
        out.append(types.Trajectory(obs=x.astype(np.float32), acts=u.astype(np.float32), infos=None, terminal=True))
    return out


def test_excitation_reads_the_share_of_action_noise() -> None:
    smooth = action_excitation(_trajs(0.0))
    assert smooth < 0.01
    trajs = _trajs(0.5)
    acts = np.concatenate([t.acts for t in trajs])
    share = 0.5**2 / acts.var()  # the noise's share of the action variance
    assert action_excitation(trajs) == pytest.approx(share, rel=0.3)
    assert action_excitation(trajs) == action_excitation(trajs)  # seeded


@pytest.mark.parametrize("env_id", ["Hopper-v4", "Walker2d-v4", "MountainCarContinuous-v0", "InvertedDoublePendulum-v4"])
def test_shipped_kinds_fall_either_side_of_the_threshold(env_id: str) -> None:
    for seed in (0, 1):
        assert action_excitation(demos.load(env_id, 5, "deterministic"), seed=seed) < EXCITATION_WARNING / 3
        assert action_excitation(demos.load(env_id, 5, "stochastic"), seed=seed) > 5 * EXCITATION_WARNING


def test_rmbil_warns_on_deterministic_demonstrations_only() -> None:
    with pytest.warns(UnidentifiableActionWarning, match="not explained by their states.*stochastic") as record:
        model = RMBIL(_trajs(0.0, n=3))
    assert {w.filename for w in record if w.category is UnidentifiableActionWarning} == {__file__}  # the caller's line
    assert model.action_excitation is not None and model.action_excitation < EXCITATION_WARNING
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnidentifiableActionWarning)
        assert RMBIL(_trajs(0.5, n=3)).action_excitation > EXCITATION_WARNING


def test_step_std_is_per_trajectory_normalized_and_floored() -> None:
    # Two trajectories far apart: a step that crossed from one to the other would swamp dimension 0's spread.
    ramp = np.stack([np.arange(5.0), np.zeros(5)], axis=1).astype(np.float32)  # dim 0 steps by 1, dim 1 constant
    trajs = [
        types.Trajectory(obs=ramp, acts=np.zeros((4, 1), np.float32), infos=None, terminal=True),
        types.Trajectory(obs=ramp + [100.0, 0.0], acts=np.zeros((4, 1), np.float32), infos=None, terminal=True),
    ]
    norm = Normalizer(2)
    norm.std.copy_(torch.tensor([2.0, 1.0]))  # dim 0 in units of 2
    std = normalized_step_std(trajs, norm, torch.device("cpu"))
    assert std[0].item() == pytest.approx(1e-3)  # every normalized step is 0.5: no spread, the floor
    assert std[1].item() == pytest.approx(1e-3)
    trajs[1] = types.Trajectory(obs=2 * ramp, acts=np.zeros((4, 1), np.float32), infos=None, terminal=True)
    std = normalized_step_std(trajs, norm, torch.device("cpu"))
    assert std[0].item() == pytest.approx(0.25)  # steps 0.5 and 1.0 in equal numbers


def test_phase_windows_split_at_phase_one_horizon_and_lengthen_only_the_controller_windows() -> None:
    trajs, cpu = _trajs(0.1, n=3, steps=40), torch.device("cpu")
    obs_norm, act_norm = Normalizer(3), Normalizer(1)
    data, val, ctrl, ctrl_val = phase_windows(trajs, 0.25, 4, 4, obs_norm, act_norm, cpu)
    assert ctrl is data and ctrl_val is val  # one horizon: one set of windows
    longer = phase_windows(trajs, 0.25, 4, 8, obs_norm, act_norm, cpu)
    torch.testing.assert_close(longer[0].starts, data.starts)  # phase 1's windows do not move
    torch.testing.assert_close(longer[1].starts, val.starts)
    assert len(longer[2].starts) == len(data.starts) - 4 * 3 and len(longer[3].starts) == len(val.starts) - 4 * 3
    with pytest.raises(ValueError, match="controller_horizon=31"):  # 40 steps: 30 in training, 10 held out
        phase_windows(trajs, 0.25, 4, 31, obs_norm, act_norm, cpu)
