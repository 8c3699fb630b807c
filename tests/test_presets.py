"""Presets are data: Table 3 of the appendix, the CPU default, and overrides."""

from __future__ import annotations

import pytest

from sb3_rmbil.presets import PRESETS, RMBILConfig, make_config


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
