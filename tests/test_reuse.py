"""The public seam to reuse trained parts: RMBIL.with_settings and RMBIL.from_parts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb3_rmbil import RMBIL
from tests import input_affine

TINY = dict(preset="tiny", horizon=4, dynamics_epochs=2, controller_epochs=1, robust_epochs=1, generator_epochs=1)


@pytest.fixture(scope="module")
def trained() -> RMBIL:
    torch.set_num_threads(1)
    env = input_affine.InputAffineEnv()
    model = RMBIL(
        input_affine.demonstrations(n_episodes=2, seed=5),
        observation_space=env.observation_space,
        action_space=env.action_space,
        rng=np.random.default_rng(0),
        **TINY,
    )
    return model.learn(progress_bar=False)


def test_with_settings_copies_every_trained_part(trained) -> None:
    copy_ = trained.with_settings(sigma_x=0.0)
    assert copy_.config.sigma_x == 0.0 and trained.config.sigma_x != 0.0
    obs = np.array([[0.5, -0.5]], np.float32)
    np.testing.assert_array_equal(
        copy_.policy.predict(obs, deterministic=True)[0], trained.policy.predict(obs, deterministic=True)[0]
    )
    copy_.train_controller(1, progress_bar=False)  # training the copy leaves the original alone
    assert any(
        not torch.equal(a, b) for a, b in zip(copy_.controller.parameters(), trained.controller.parameters(), strict=True)
    )


def test_with_settings_rescales_what_depends_on_the_gain(trained) -> None:
    k = trained.config.gain
    copy_ = trained.with_settings(gain=10 * k)
    assert copy_.controller.train_gain == 10 * k and copy_.policy.gain == 10 * k
    # The controller's input is nu / K_train, so its actions at the new training gain are the old ones.
    obs = np.array([[0.5, -0.5], [1.0, 0.2]], np.float32)
    np.testing.assert_allclose(
        copy_.policy.predict(obs, deterministic=True)[0],
        trained.policy.predict(obs, deterministic=True)[0],
        rtol=1e-5,
        atol=1e-6,
    )


def test_with_settings_rebuilds_the_windows_for_a_new_horizon(trained) -> None:
    copy_ = trained.with_settings(horizon=2)
    assert len(copy_._data.starts) > len(trained._data.starts)


def test_with_settings_refuses_what_a_trained_model_cannot_change(trained) -> None:
    with pytest.raises(ValueError, match="dynamics_hidden"):
        trained.with_settings(dynamics_hidden=(8,))
    with pytest.raises(ValueError, match="solver"):
        trained.with_settings(solver="euler")
    with pytest.raises(TypeError, match="Unknown RMBIL hyperparameter"):
        trained.with_settings(gian=1.0)


def test_from_parts_reuses_the_neural_ode_and_records_it(trained) -> None:
    demos = input_affine.demonstrations(n_episodes=2, seed=5)
    mbil = RMBIL.from_parts(demos, trained, rng=np.random.default_rng(1), **{**TINY, "sigma_x": 0.0})
    for key, value in trained.dynamics.state_dict().items():
        torch.testing.assert_close(mbil.dynamics.state_dict()[key], value, rtol=0, atol=0)
    mbil.learn(progress_bar=False)
    assert mbil.history[0].phase == "dynamics" and mbil.history[0].status == "reused"
    for key, value in trained.dynamics.state_dict().items():  # phase 1 was not trained again
        torch.testing.assert_close(mbil.dynamics.state_dict()[key], value, rtol=0, atol=0)


def test_from_parts_refuses_other_data_or_dynamics_settings(trained) -> None:
    other = input_affine.demonstrations(n_episodes=2, seed=6)
    with pytest.raises(ValueError, match="other demonstrations"):
        RMBIL.from_parts(other, trained, **TINY)
    demos = input_affine.demonstrations(n_episodes=2, seed=5)
    with pytest.raises(ValueError, match="dynamics_lr"):
        RMBIL.from_parts(demos, trained, **{**TINY, "dynamics_lr": 0.5})


def test_with_settings_rebuilds_the_held_out_split() -> None:
    model = RMBIL(input_affine.demonstrations(2, seed=0), preset="tiny", device="cpu", rng=np.random.default_rng(0))
    assert model._val is None
    split = model.with_settings(validation_fraction=0.2)
    assert split._val is not None and len(split._data.starts) < len(model._data.starts)
