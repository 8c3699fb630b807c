"""RMBIL and MBIL cells of the harness: MBIL on its RMBIL cell's Neural ODE (and what it refuses), ensemble cells,
and the resume of an interrupted ensemble cell from its finished members."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import methods as M
from benchmarks.harness import cells, storage
from benchmarks.harness import config as hconfig
from tests.harness_settings import TINY_RMBIL, harness_config


def test_mbil_is_rmbil_without_noise_and_with_the_same_controller_epochs() -> None:
    from sb3_rmbil.presets import make_config

    cfg = make_config("default")
    mbil = M.make_learner("mbil")
    assert mbil._overrides() == {"sigma_x": 0.0, "controller_epochs": cfg.controller_epochs + cfg.robust_epochs}
    plain = M.make_learner("mbil", equalize_epochs=False)
    assert plain._overrides() == {"sigma_x": 0.0}


def _tiny_rmbil_run(run_dir: Path, mbil_overrides: dict | None = None) -> hconfig.HarnessConfig:
    settings = {
        "rmbil": dict(overrides=TINY_RMBIL, eval_gains=[0.1]),
        "mbil": dict(overrides={**TINY_RMBIL, **(mbil_overrides or {})}),
    }
    return harness_config(run_dir, method_settings=settings)


def test_mbil_starts_from_the_rmbil_cell_neural_ode(tmp_path: Path) -> None:
    config = _tiny_rmbil_run(tmp_path / "run")
    storage.open_run(config, ["mbil"])
    assert (config.run_dir / "methods" / "rmbil.json").is_file()  # the companion's settings are recorded too
    mbil, info = cells.ensure_fit(config, "Hopper-v4", "mbil", 1, 0)
    rmbil_dir = cells.fit_dir(config, "Hopper-v4", "rmbil", 1, 0)
    assert (rmbil_dir / "fit.json").is_file()
    rmbil_info = json.loads((rmbil_dir / "fit.json").read_text())
    rmbil, _ = cells.ensure_fit(config, "Hopper-v4", "rmbil", 1, 0)
    for key, value in rmbil.model.dynamics.state_dict().items():
        np.testing.assert_array_equal(mbil.model.dynamics.state_dict()[key].numpy(), value.numpy())
    assert info["phases"][0]["phase"] == "dynamics" and info["phases"][0]["status"] == "reused"
    assert info["dynamics_from"]["fit"] == str(rmbil_dir.relative_to(config.run_dir))
    rmbil_dyn = next(p for p in rmbil_info["phases"] if p["phase"] == "dynamics")
    assert info["reused_seconds"] == pytest.approx(rmbil_dyn["seconds"])
    assert info["fit_seconds"] == pytest.approx(info["own_fit_seconds"] + rmbil_dyn["seconds"])
    assert info["rmbil_config"]["sigma_x"] == 0.0
    # The loaded MBIL fit keeps the same dynamics.
    reloaded, _ = cells.ensure_fit(config, "Hopper-v4", "mbil", 1, 0)
    for key, value in rmbil.model.dynamics.state_dict().items():
        np.testing.assert_array_equal(reloaded.model.dynamics.state_dict()[key].numpy(), value.numpy())


def test_mbil_refuses_a_neural_ode_trained_with_other_settings(tmp_path: Path) -> None:
    config = _tiny_rmbil_run(tmp_path / "run", mbil_overrides=dict(dynamics_hidden=(8,)))
    with pytest.raises(ValueError, match="dynamics_hidden"):
        cells.ensure_fit(config, "Hopper-v4", "mbil", 1, 0)
    assert not cells.fit_dir(config, "Hopper-v4", "mbil", 1, 0).exists()


def test_mbil_refuses_a_neural_ode_of_other_demonstrations(tmp_path: Path) -> None:
    config = _tiny_rmbil_run(tmp_path / "run")
    donor, donor_info = cells.ensure_fit(config, "Hopper-v4", "rmbil", 1, 0)
    mbil = config.learner("mbil")
    mbil.use_companion(donor, donor_info, "donor")
    other = cells.load_demos("Hopper-v4", [7], "stochastic", 50)
    with pytest.raises(ValueError, match="other demonstrations"):
        mbil.fit(other, "Hopper-v4", seed=0, progress_bar=False)


def test_an_rmbil_ensemble_cell_fits_its_members_and_mbil_shares_their_neural_odes(tmp_path: Path) -> None:
    from benchmarks.seeds import MEMBER_SEED_STRIDE

    settings = {
        "rmbil": dict(overrides=TINY_RMBIL, eval_gains=[0.1], n_members=2),
        "mbil": dict(overrides=TINY_RMBIL, n_members=2),
    }
    config = harness_config(tmp_path / "run", method_settings=settings)
    storage.open_run(config, ["mbil"])
    mbil, info = cells.ensure_fit(config, "Hopper-v4", "mbil", 1, 0)
    rmbil, rinfo = cells.ensure_fit(config, "Hopper-v4", "rmbil", 1, 0)  # loaded from its folder
    assert rinfo["member_seeds"] == [0, MEMBER_SEED_STRIDE] == rmbil.model.seeds
    assert [p["member"] for p in rinfo["phases"]] == [0] * 5 + [1] * 5  # the default's five phases each
    for donor, member in zip(rmbil.model.members, mbil.model.members, strict=True):
        for key, value in donor.dynamics.state_dict().items():
            np.testing.assert_array_equal(member.dynamics.state_dict()[key].numpy(), value.numpy())
    dynamics_seconds = [p["seconds"] for p in rinfo["phases"] if p["phase"] == "dynamics"]
    assert info["reused_seconds"] == pytest.approx(sum(dynamics_seconds))
    # Member 0 is the one-model fit of the cell's seed.
    single = M.make_learner("rmbil", overrides=TINY_RMBIL, eval_gains=[0.1])
    trajs = cells.load_demos("Hopper-v4", rinfo["demo_indices"], "stochastic", 50)
    single.fit(trajs, "Hopper-v4", 0, progress_bar=False)
    obs = np.asarray(trajs[0].obs[:9], dtype=np.float32)
    member0 = rmbil.model.members[0].policy.predict(obs, deterministic=True)[0]
    np.testing.assert_array_equal(member0, single.policy.predict(obs, deterministic=True)[0])
    assert not np.allclose(rmbil.policy.predict(obs, deterministic=True)[0], member0)
    assert "n_members" not in single.fingerprint() and config.learner("rmbil").fingerprint()["n_members"] == 2
    # A field added later is left out at its old meaning, so folders written before it still resume.
    assert "generator_members" not in single.fingerprint()["config"]
    five = M.make_learner("rmbil", overrides={**TINY_RMBIL, "generator_members": 5})
    assert five.fingerprint()["config"]["generator_members"] == 5


def test_an_interrupted_ensemble_cell_resumes_from_its_finished_members(tmp_path: Path, monkeypatch) -> None:
    from sb3_rmbil.rmbil import RMBIL

    settings = {"rmbil": dict(overrides=TINY_RMBIL, eval_gains=[0.1], n_members=2)}
    config = harness_config(tmp_path / "run", method_settings=settings)
    final = cells.fit_dir(config, "Hopper-v4", "rmbil", 1, 0)
    work = final.with_name(f".{final.name}.work")
    learn, calls = RMBIL.learn, []

    def interrupted(self, *args, **kwargs):  # noqa: ANN001, ANN202
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return learn(self, *args, **kwargs)

    monkeypatch.setattr(RMBIL, "learn", interrupted)
    with pytest.raises(KeyboardInterrupt):
        cells.ensure_fit(config, "Hopper-v4", "rmbil", 1, 0)
    assert not final.exists() and [p.name for p in work.iterdir()] == ["member0_seed0.zip"]
    monkeypatch.setattr(RMBIL, "learn", learn)
    learner, info = cells.ensure_fit(config, "Hopper-v4", "rmbil", 1, 0)
    assert info["resumed_members"] == [0] and learner.model.resumed == [0]  # member 0 was loaded, member 1 trained
    assert [p["member"] for p in info["phases"]] == [0] * 5 + [1] * 5  # the loaded member's phases as it ran them
    resumed_seconds = sum(p["seconds"] for p in info["phases"] if p["member"] == 0)
    assert resumed_seconds > 0 and info["resumed_seconds"] == pytest.approx(resumed_seconds)
    assert info["fit_seconds"] == pytest.approx(info["own_fit_seconds"] + resumed_seconds)
    assert (final / "fit.json").is_file() and not work.exists()


def test_mbil_refuses_an_rmbil_cell_with_other_members(tmp_path: Path) -> None:
    settings = {"rmbil": dict(overrides=TINY_RMBIL, eval_gains=[0.1], n_members=2), "mbil": dict(overrides=TINY_RMBIL)}
    config = harness_config(tmp_path / "run", method_settings=settings)
    with pytest.raises(ValueError, match="other members"):
        cells.ensure_fit(config, "Hopper-v4", "mbil", 1, 0)


def test_mbil_without_companion_trains_its_own_dynamics() -> None:
    mbil = M.make_learner("mbil", overrides=TINY_RMBIL)
    assert mbil.companion() == "rmbil"
    assert M.make_learner("mbil", reuse_dynamics=False).companion() is None
    trajs = cells.load_demos("Hopper-v4", [0], "stochastic", 50)
    info = mbil.fit(trajs, "Hopper-v4", seed=0, progress_bar=False)
    assert info["dynamics_from"] is None and info["phases"][0]["status"] != "skipped"
    assert "reused_seconds" not in info
