"""Presets are data: Table 3 of the appendix, the CPU default, and overrides."""

from __future__ import annotations

import warnings

import pytest

from sb3_rmbil.presets import PRESETS, RMBILConfig, SamplePeriodWarning, make_config, resolve_sample_period


def test_paper_preset_is_table_3() -> None:
    cfg = make_config("paper")
    assert cfg.dynamics_hidden == (800, 800) and cfg.controller_hidden == (320, 320) and cfg.generator_hidden == (320, 320)
    assert cfg.activation == "elu" and cfg.batch_size == 2048 and cfg.sigma_x == 0.25
    assert (cfg.dynamics_lr, cfg.controller_lr, cfg.generator_lr) == (1e-2, 1e-3, 1e-3)
    assert (cfg.lr_decay, cfg.lr_decay_every) == (0.5, 100)
    assert (cfg.dynamics_epochs, cfg.controller_epochs, cfg.robust_epochs, cfg.generator_epochs) == (400, 180, 220, 1000)
    assert 5 <= cfg.latent_dim <= 10 and 4 <= cfg.horizon <= 25
    assert cfg.rtol == cfg.atol == cfg.dynamics_tol == cfg.controller_tol == cfg.robust_tol == 1e-4
    assert cfg.solver == "dopri5" and cfg.gain == 0.1


def test_overrides_and_errors() -> None:
    assert make_config("default", horizon=4).horizon == 4
    with pytest.raises(ValueError, match="Unknown preset .*valid names are"):
        make_config("fastest")
    with pytest.raises(TypeError, match="horizon"):
        make_config("default", horizn=4)
    with pytest.raises(ValueError, match="solver"):
        make_config("default", solver="adams")
    with pytest.raises(ValueError, match="K_n"):
        RMBILConfig(gain=0.0)
    assert set(PRESETS) >= {"paper", "default", "tiny"}


@pytest.mark.parametrize(
    ("overrides", "error", "message"),
    [
        (dict(dynamics_hidden=256), TypeError, "dynamics_hidden must be a sequence of layer widths"),
        (dict(dynamics_hidden=(64, 0)), TypeError, "dynamics_hidden"),
        (dict(horizon="5"), TypeError, "horizon must be an integer"),
        (dict(dynamics_epochs=2.5), TypeError, "dynamics_epochs must be an integer"),
        (dict(adjoint=1), TypeError, "adjoint must be True or False"),
        (dict(controller_lr=-1e-3), ValueError, "controller_lr must be > 0"),
        (dict(dynamics_tol=-1.0), ValueError, "dynamics_tol must be >= 0"),
        (dict(lr_decay=1.5), ValueError, "lr_decay must be in"),
        (dict(max_grad_norm=0.0), ValueError, "max_grad_norm must be > 0"),
        (dict(gain=float("nan")), TypeError, "gain must be a number"),
    ],
)
def test_types_and_ranges_are_checked_before_training(overrides, error, message) -> None:
    with pytest.raises(error, match=message):
        make_config("default", **overrides)


def test_valid_values_are_normalized() -> None:
    cfg = make_config("default", dynamics_hidden=[64, 64], gain=1, max_grad_norm=None, windows_per_epoch=None)
    assert cfg.dynamics_hidden == (64, 64) and isinstance(cfg.gain, float) and cfg.max_grad_norm is None


def test_a_missing_sample_period_warns_only_where_it_changes_the_fit() -> None:
    with pytest.warns(SamplePeriodWarning, match=r"sample_period=env\.unwrapped\.dt") as record:
        assert resolve_sample_period(None, "period", stacklevel=2) == 1.0
    assert {w.filename for w in record} == {__file__}  # the caller's line
    with warnings.catch_warnings():
        warnings.simplefilter("error", SamplePeriodWarning)
        assert resolve_sample_period(None, "sample") == 1.0
        assert resolve_sample_period(0.008, "period") == 0.008
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="sample_period must be a finite positive"):
            resolve_sample_period(bad, "sample")
