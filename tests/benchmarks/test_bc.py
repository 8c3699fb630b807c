"""BC (``benchmarks/methods/bc.py``): the ensemble's mean action, save and load, and the members' checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from benchmarks import methods as M
from benchmarks.harness import cells


def test_bc_ensemble_acts_with_the_mean_of_its_members_and_round_trips(tmp_path: Path) -> None:
    demos = cells.load_demos("Hopper-v4", [0, 1])
    learner = M.make_learner("bc", n_epochs=1, n_members=3, log_interval=10_000)
    info = learner.fit(demos, "Hopper-v4", 0, progress_bar=False)
    members = learner.policy.members
    assert len(members) == 3 and len(info["members"]) == 3
    assert len({m["seed"] for m in info["members"]}) == 3  # the members differ by seed
    obs = th.as_tensor(np.asarray(demos[0].obs[:7], dtype=np.float32))
    with th.no_grad():
        mean = th.stack([m._predict(obs, deterministic=True) for m in members]).mean(0)
        assert th.allclose(learner.policy._predict(obs), mean)
        assert not th.allclose(members[0]._predict(obs, deterministic=True), mean)
    learner.save(tmp_path)
    again = M.BCLearner.load(tmp_path, "Hopper-v4", info["settings"])
    np.testing.assert_array_equal(
        again.policy.predict(obs.numpy(), deterministic=True)[0], learner.policy.predict(obs.numpy(), deterministic=True)[0]
    )


def test_bc_members_resume_from_the_checkpoint_folder_and_refuse_another_fits(tmp_path: Path) -> None:
    from benchmarks.methods.bc import BC_DEFAULTS, train_bc
    from benchmarks.seeds import MEMBER_SEED_STRIDE

    demos = cells.load_demos("Hopper-v4", [0, 1, 2], "stochastic", 60)
    env = gym.make("Hopper-v4")
    settings = dict(BC_DEFAULTS, n_epochs=2, n_members=2, log_interval=10_000)

    def fit(folder: Path, **changes):  # noqa: ANN003, ANN202
        return train_bc(demos, env.observation_space, env.action_space, 3, dict(settings, **changes), None, False, folder)

    first = fit(tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["bc_member0_seed3.pt", f"bc_member1_seed{3 + MEMBER_SEED_STRIDE}.pt"] and first.resumed == []
    (tmp_path / names[1]).unlink()  # as if the fit had been stopped while training member 1
    again = fit(tmp_path)
    assert again.resumed == [0] and again.resumed_seconds == pytest.approx(first.members[0]["seconds"])
    assert again.gradient_steps == first.gradient_steps and again.validation_mse == pytest.approx(first.validation_mse)
    np.testing.assert_allclose([m["validation_curve"] for m in again.members], [m["validation_curve"] for m in first.members])
    obs = np.asarray(demos[0].obs[:9], dtype=np.float32)
    np.testing.assert_allclose(again.policy.predict(obs)[0], first.policy.predict(obs)[0], atol=1e-6)
    with pytest.raises(ValueError, match="holds a BC member of another fit"):
        fit(tmp_path, l2_weight=1e-3)
    fit(tmp_path, log_interval=7)  # a setting that does not change a member resumes


def test_a_member_file_written_before_the_normalizer_setting_resumes_only_a_demo_normalized_fit(tmp_path: Path) -> None:
    from benchmarks.methods.bc import BC_DEFAULTS, train_bc

    demos = cells.load_demos("Hopper-v4", [0, 1], "stochastic", 40)
    env = gym.make("Hopper-v4")
    settings = dict(BC_DEFAULTS, n_epochs=1, n_members=1, log_interval=10_000)

    def fit(**changes):  # noqa: ANN003, ANN202
        return train_bc(demos, env.observation_space, env.action_space, 5, dict(settings, **changes), None, False, tmp_path)

    first = fit()
    (member,) = tmp_path.iterdir()
    stored = th.load(member, weights_only=True)
    meta = json.loads(stored["meta"])
    del meta["fingerprint"]["settings"]["normalizer"]  # as the code before the setting wrote it
    th.save(dict(state=stored["state"], meta=json.dumps(meta)), member)
    again = fit()
    assert again.resumed == [0] and again.validation_mse == pytest.approx(first.validation_mse)
    with pytest.raises(ValueError, match="holds a BC member of another fit"):
        fit(normalizer="none")  # the old file holds a demo-normalized member


def test_a_fit_given_no_log_dir_leaves_no_folders_in_the_temp_dir(tmp_path: Path, monkeypatch) -> None:
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    demos = cells.load_demos("Hopper-v4", [0, 1, 2], "stochastic", 40)
    M.make_learner("bc", n_epochs=1, n_members=2).fit(demos, "Hopper-v4", 0, progress_bar=False)
    M.make_learner("dart", rounds=1, episodes_per_round=1, max_episode_steps=20, n_epochs=1, n_members=1).fit(
        demos, "Hopper-v4", 0, progress_bar=False
    )
    assert list(tmp_path.iterdir()) == []  # the fits' scratch folder (DART's accumulate_means needs one) is removed


def test_bc_without_input_normalization_trains_saves_and_loads_and_old_run_folders_still_resume(tmp_path: Path) -> None:
    from benchmarks.methods.policies import DemoNormalizeExtractor

    demos = cells.load_demos("Hopper-v4", [0, 1], "stochastic", 40)
    raw = M.make_learner("bc", normalizer="none", n_epochs=1, n_members=2, log_interval=10_000)
    info = raw.fit(demos, "Hopper-v4", 0, progress_bar=False)
    assert not any(isinstance(m.features_extractor, DemoNormalizeExtractor) for m in raw.policy.members)
    raw.save(tmp_path)
    again = M.BCLearner.load(tmp_path, "Hopper-v4", info["settings"])
    obs = np.asarray(demos[0].obs[:7], dtype=np.float32)
    np.testing.assert_array_equal(again.policy.predict(obs)[0], raw.policy.predict(obs)[0])
    # A run folder written before the setting existed holds demo-normalized BC: it compares equal to the default.
    default = M.make_learner("bc")
    written_before = {k: v for k, v in default.settings.items() if k != "normalizer"}
    assert default.comparable(written_before) == default.fingerprint() != raw.fingerprint()
    with pytest.raises(ValueError, match="Unknown normalizer 'minmax'"):
        M.make_learner("bc", normalizer="minmax", n_epochs=1, n_members=1).fit(demos, "Hopper-v4", 0, progress_bar=False)
