"""The generator tuning cells: one base fit per seed, a fresh CVAE per variant, cells written once."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks.ablations import generator_tuning

#: A base fit in seconds: the tiny preset with one short epoch per phase.
BASE = ["--base-set", "preset=tiny", "--base-set", "windows_per_epoch=256"]
BASE += [f"--base-set={phase}_epochs=1" for phase in ("dynamics", "controller", "robust", "generator")]


def test_variants_share_the_base_fit_and_differ_only_in_the_cvae(tmp_path: Path) -> None:
    common = ["--env", "FetchReach-v2", "--demos", "2", "--seeds", "100", "--episodes", "2", "--out", str(tmp_path)]
    generator_tuning.main([*common, *BASE, "--name", "plain"])
    generator_tuning.main([*common, *BASE, "--name", "wd", "--set", "generator_weight_decay=3"])
    plain = json.loads((tmp_path / "FetchReach-v2" / "plain" / "n2_s100.json").read_text())
    decayed = json.loads((tmp_path / "FetchReach-v2" / "wd" / "n2_s100.json").read_text())
    assert plain["eval_seed"] == decayed["eval_seed"] == 4_100_000 and len(plain["successes"]) == 2
    assert decayed["overrides"] == {"generator_weight_decay": 3} and plain["overrides"] == {}
    assert plain["base_fit_seconds"] == decayed["base_fit_seconds"]  # one base fit, loaded the second time
    assert plain["reference_mse"] != decayed["reference_mse"] and plain["action_r2"] <= 1
    fits = list((tmp_path / "fits").rglob("rmbil.zip"))
    assert len(fits) == 1
    stamp = fits[0].stat().st_mtime_ns
    generator_tuning.main([*common, *BASE, "--name", "plain_again"])  # the same variant, on the loaded fit
    again = json.loads((tmp_path / "FetchReach-v2" / "plain_again" / "n2_s100.json").read_text())
    assert again["reference_mse"] == plain["reference_mse"]  # same initial weights and batch draws
    generator_tuning.main([*common, *BASE, "--name", "plain"])  # finished: skipped
    assert fits[0].stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="fitted with"):
        generator_tuning.main([*common, "--name", "other"])  # the default base settings: not the stored fit's
    with pytest.raises(SystemExit):
        generator_tuning.main([*common, *BASE, "--name", "x", "--set", "eval_gains=[1.0]"])  # not a CVAE setting


def test_a_fresh_generator_is_seeded_and_keeps_the_step_scale(tmp_path: Path) -> None:
    from sb3_rmbil import RMBIL, demos

    model = RMBIL(demos.load("FetchReach-v2", 2), preset="tiny", windows_per_epoch=256)
    model.generator.step_scale.fill_(0.5)
    a = generator_tuning.with_fresh_generator(model, {}, 7)
    b = generator_tuning.with_fresh_generator(model, {"generator_weight_decay": 1.0}, 7)
    for p, q in zip(a.generator.parameters(), b.generator.parameters(), strict=True):
        assert torch.equal(p, q)
    assert torch.all(a.generator.step_scale == 0.5) and b.config.generator_weight_decay == 1.0


def test_another_draw_and_a_cvae_ensemble_on_the_same_fit(tmp_path: Path) -> None:
    from sb3_rmbil import RMBIL, demos
    from sb3_rmbil.generator import CVAEEnsemble

    model = RMBIL(demos.load("Pendulum-v1", 2), preset="tiny", windows_per_epoch=256)
    model.generator.step_scale.fill_(0.5)
    own, again, other = (generator_tuning.with_fresh_generator(model, {}, 7, draw) for draw in (0, 0, 1))
    assert all(torch.equal(p, q) for p, q in zip(own.generator.parameters(), again.generator.parameters(), strict=True))
    assert not torch.equal(next(own.generator.parameters()), next(other.generator.parameters()))
    assert own._torch_gen.initial_seed() == model._torch_gen.initial_seed() != other._torch_gen.initial_seed()
    with pytest.raises(ValueError, match="generator_members"):
        generator_tuning.with_fresh_generator(model, {"generator_members": 0}, 7)
    with pytest.raises(ValueError, match="draw"):
        generator_tuning.with_fresh_generator(model, {}, 7, -1)
    five = generator_tuning.with_fresh_generator(model, {"generator_members": 5}, 7)
    assert isinstance(five.generator, CVAEEnsemble) and len(five.generator.members) == 5
    assert five.config.generator_members == 5 and model.config.generator_members == 1
    assert five.policy.generator is five.generator and model.policy.generator is model.generator  # base untouched
    assert all(torch.all(m.step_scale == 0.5) for m in five.generator.members)
    five.train_generator(n_epochs=1, progress_bar=False)  # trains the members the policy tracks
    obs = np.zeros((1, model.observation_space.shape[0]), dtype=np.float32)
    five.save(tmp_path / "five.zip")  # the config and the networks agree: it loads as a 5-CVAE fit
    loaded = RMBIL.load(tmp_path / "five.zip")
    assert isinstance(loaded.generator, CVAEEnsemble) and len(loaded.generator.members) == 5
    np.testing.assert_allclose(
        loaded.policy.predict(obs, deterministic=True)[0], five.policy.predict(obs, deterministic=True)[0]
    )


def test_a_fresh_generator_of_another_shape_on_the_same_fit(tmp_path: Path) -> None:
    from sb3_rmbil import RMBIL, demos

    model = RMBIL(demos.load("Pendulum-v1", 2), preset="tiny", windows_per_epoch=256)
    model.generator.step_scale.fill_(0.5)
    deep = generator_tuning.with_fresh_generator(model, {"generator_hidden": [16, 16, 16], "latent_dim": 3}, 7)
    linears = [m for m in deep.generator.decoder.modules() if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linears] == [16, 16, 16, model.generator.state_dim]
    assert linears[0].in_features == 3 + model.generator.state_dim and deep.generator.latent_dim == 3
    assert deep.config.generator_hidden == (16, 16, 16) and deep.config.latent_dim == 3
    assert model.config.generator_hidden != (16, 16, 16) and model.policy.generator is model.generator  # base untouched
    assert torch.all(deep.generator.step_scale == 0.5) and deep.policy.generator is deep.generator
    deep.train_generator(n_epochs=1, progress_bar=False)
    deep.save(tmp_path / "deep.zip")  # the config and the networks agree: it loads with the new shape
    loaded = RMBIL.load(tmp_path / "deep.zip")
    obs = np.zeros((1, model.observation_space.shape[0]), dtype=np.float32)
    np.testing.assert_allclose(
        loaded.policy.predict(obs, deterministic=True)[0], deep.policy.predict(obs, deterministic=True)[0]
    )
    with pytest.raises(ValueError, match="latent_dim"):
        generator_tuning.with_fresh_generator(model, {"latent_dim": 0}, 7)


def test_a_fresh_reachable_generator_on_the_same_fit_steps_its_neural_ode(tmp_path: Path) -> None:
    from sb3_rmbil import RMBIL, demos
    from sb3_rmbil.generator import ReachableGenerator

    model = RMBIL(demos.load("Pendulum-v1", 2), preset="tiny", windows_per_epoch=256)
    model.generator.step_scale.fill_(0.5)
    reach = generator_tuning.with_fresh_generator(model, {"generator_kind": "reachable"}, 7)
    gen = reach.generator
    assert isinstance(gen, ReachableGenerator) and gen.dynamics is reach.dynamics and reach.policy.generator is gen
    assert reach.config.generator_kind == "reachable" and model.config.generator_kind == "cvae"  # base untouched
    assert torch.all(gen.step_scale == 0.5)
    torch.testing.assert_close(gen.action_high, reach.normalized_action_bounds()[1])
    reach.train_generator(n_epochs=1, progress_bar=False)
    reach.save(tmp_path / "reach.zip")
    loaded = RMBIL.load(tmp_path / "reach.zip")
    obs = np.zeros((1, model.observation_space.shape[0]), dtype=np.float32)
    np.testing.assert_array_equal(
        loaded.policy.predict(obs, deterministic=True)[0], reach.policy.predict(obs, deterministic=True)[0]
    )


def test_deterministic_demonstrations_get_their_own_base_fit_and_cell(tmp_path: Path) -> None:
    common = ["--env", "Pendulum-v1", "--demos", "2", "--seeds", "100", "--episodes", "1", "--out", str(tmp_path)]
    for kind in ("stochastic", "deterministic"):
        generator_tuning.main([*common, *BASE, "--name", "plain", "--demo-kind", kind])
    stochastic = json.loads((tmp_path / "Pendulum-v1" / "plain" / "n2_s100.json").read_text())
    deterministic = json.loads((tmp_path / "Pendulum-v1" / "plain" / "n2_s100_deterministic.json").read_text())
    assert stochastic["demo_kind"] == "stochastic" and deterministic["demo_kind"] == "deterministic"
    assert sorted(p.parent.name for p in (tmp_path / "fits").rglob("rmbil.zip")) == ["n2_s100", "n2_s100_deterministic"]
    assert stochastic["reference_mse"] != deterministic["reference_mse"]
    with pytest.raises(SystemExit):  # refused before any fit
        generator_tuning.main([*common, *BASE, "--name", "plain", "--demo-kind", "noisy"])


def test_a_variant_with_the_closed_loop_refinement_runs_it_after_the_fresh_cvae(tmp_path: Path) -> None:
    common = ["--env", "Pendulum-v1", "--demos", "2", "--seeds", "100", "--episodes", "2", "--out", str(tmp_path)]
    generator_tuning.main([*common, *BASE, "--name", "plain"])
    generator_tuning.main([*common, *BASE, "--name", "cl", "--set", "generator_closed_loop_epochs=2"])
    plain = json.loads((tmp_path / "Pendulum-v1" / "plain" / "n2_s100.json").read_text())
    refined = json.loads((tmp_path / "Pendulum-v1" / "cl" / "n2_s100.json").read_text())
    assert "generator_closed_loop" not in plain
    assert refined["generator_closed_loop"]["epochs"] == 2 and refined["generator_closed_loop"]["status"] == "max_epochs"
    assert refined["generator"]["loss"] == plain["generator"]["loss"]  # the same fresh CVAE before the refinement
    assert refined["reference_mse"] != plain["reference_mse"]  # and the refinement changed it
