"""The benchmark harness: method registry, resumable write-once cells, output files, DART's noise estimate."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks import experiments
from benchmarks import methods as M
from benchmarks.harness import cells, storage
from benchmarks.harness import config as hconfig
from benchmarks.harness.presets import HARNESS_PRESETS
from benchmarks.methods import dart
from sb3_rmbil.presets import RMBILConfig
from tests.harness_settings import TINY_RMBIL

#: A BC fit of a few batches on one truncated demonstration: seconds.
TINY_BC = {"bc": dict(n_batches=5, log_interval=1)}


def _config(run_dir: Path, **kwargs) -> hconfig.HarnessConfig:
    base = dict(method_settings=TINY_BC, eval_episodes=1, max_demo_steps=50, eval_envs=1, progress=False)
    return hconfig.HarnessConfig(run_dir=run_dir, **{**base, **kwargs})


# ---------------------------------------------------------------------------------------------------------- registry
def test_registry_has_every_method() -> None:
    assert set(M.METHODS) == {"rmbil", "mbil", "bc", "dart", "gail"}
    for name, cls in M.METHODS.items():
        assert cls.name == name
        assert issubclass(cls, M.Learner)


def test_unknown_method_lists_valid_names() -> None:
    with pytest.raises(ValueError, match="Unknown method 'sac'") as err:
        M.make_learner("sac")
    for name in M.METHODS:
        assert name in str(err.value)
    with pytest.raises(ValueError, match="Unknown method .nope.; valid names are"):
        M.parse_methods("bc,nope")
    with pytest.raises(ValueError, match="No method"):
        M.parse_methods(" , ")
    assert M.parse_methods("bc, rmbil,bc") == ["bc", "rmbil"]


def test_unknown_setting_lists_valid_settings() -> None:
    with pytest.raises(TypeError, match="n_batches"):
        M.make_learner("bc", n_batchez=3)


def test_unknown_experiment_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="valid"):
        experiments.run_experiments(_config(tmp_path / "r"), ["fig5"], ["Hopper-v4"], ["bc"], [1], [0], [1])


def test_env_without_demonstrations_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="shipped"):
        experiments.run_experiments(_config(tmp_path / "r"), ["demos"], ["NoSuchEnv-v0"], ["bc"], [1], [0], [1])


# ---------------------------------------------------------------------------------------------------------- storage
def test_write_once_never_overwrites(tmp_path: Path) -> None:
    path = tmp_path / "a" / "cell.json"
    storage.write_json_once(path, {"x": 1})
    with pytest.raises(FileExistsError):
        storage.write_json_once(path, {"x": 2})
    assert json.loads(path.read_text()) == {"x": 1}
    assert [p.name for p in path.parent.iterdir()] == ["cell.json"]  # no temporary file left behind


def test_a_cell_written_meanwhile_by_another_process_is_kept(tmp_path: Path) -> None:
    path = tmp_path / "cells" / "c.json"
    assert storage.write_cell(path, {"by": "first"})
    with pytest.warns(UserWarning, match="another process"):
        assert not storage.write_cell(path, {"by": "second"})
    assert json.loads(path.read_text()) == {"by": "first"}


def test_demo_indices_are_nested_and_complete() -> None:
    small, large = cells.demo_indices(5, 3, 50), cells.demo_indices(10, 3, 50)
    assert set(small) <= set(large)
    assert cells.demo_indices(50, 3, 50) == list(range(50))
    with pytest.raises(ValueError):
        cells.demo_indices(51, 0, 50)


# ---------------------------------------------------------------------------------------------------------- a run
@pytest.fixture(scope="module")
def bc_run(tmp_path_factory: pytest.TempPathFactory) -> hconfig.HarnessConfig:
    """One cheap cell of the demos sweep: BC, 5 batches, one 50-step demonstration, one evaluation episode."""
    config = _config(tmp_path_factory.mktemp("bench") / "run")
    experiments.run_experiments(config, ["demos"], ["Hopper-v4"], ["bc"], [1], [0], [1])
    return config


def test_minimal_run_writes_every_output(bc_run: hconfig.HarnessConfig) -> None:
    run = bc_run.run_dir
    fit = run / "fits" / "Hopper-v4" / "bc" / "n1_s0"
    for path in (
        run / "run.json",
        run / "methods" / "bc.json",
        fit / "fit.json",
        fit / "policy.pt",
        run / "demos" / "cells" / "Hopper-v4" / "bc" / "n1_s0.json",
        run / "demos" / "returns.csv",
        run / "demos" / "table.md",
        run / "demos" / "plot.png",
    ):
        assert path.is_file() and path.stat().st_size > 0, path
    info = json.loads((fit / "fit.json").read_text())
    assert info["n_transitions"] == 50 and info["env_steps"] == 0 and info["expert_queries"] == 0
    assert info["fit_seconds"] > 0 and info["predict_us"] > 0
    assert info["cpu"] and info["cpu"] != "unknown" and info["torch_version"] == torch.__version__
    cell = json.loads((run / "demos" / "cells" / "Hopper-v4" / "bc" / "n1_s0.json").read_text())
    assert len(cell["variants"]["bc"]["returns"]) == 1
    table = (run / "demos" / "table.md").read_text()
    assert "| Hopper-v4 | bc | 1 |" in table and "predict (us)" in table
    row = next(line for line in table.splitlines() if line.startswith("| Hopper-v4 | bc | 1 |"))
    assert row.split(" | ")[4] == "-"  # no seed std from one seed
    header = (run / "demos" / "returns.csv").read_text().splitlines()[0]
    assert header.split(",")[-3:] == ["return", "length", "normalized"]


def test_resume_skips_finished_cells_and_never_rewrites(
    bc_run: hconfig.HarnessConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    cell = bc_run.run_dir / "demos" / "cells" / "Hopper-v4" / "bc" / "n1_s0.json"
    fit = bc_run.run_dir / "fits" / "Hopper-v4" / "bc" / "n1_s0" / "fit.json"
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in (cell, fit)}

    def no_fit(*args, **kwargs):
        raise AssertionError("a finished cell was fitted again")

    monkeypatch.setattr(M.BCLearner, "fit", no_fit)
    experiments.run_experiments(bc_run, ["demos"], ["Hopper-v4"], ["bc"], [1], [0], [1])
    for path, (data, mtime) in before.items():
        assert path.read_bytes() == data and path.stat().st_mtime_ns == mtime


def test_resume_adds_only_missing_cells(bc_run: hconfig.HarnessConfig, monkeypatch: pytest.MonkeyPatch) -> None:
    fitted = []
    real_fit = M.BCLearner.fit

    def counting_fit(self, demos, env_id, seed, **kwargs):
        fitted.append(seed)
        return real_fit(self, demos, env_id, seed, **kwargs)

    monkeypatch.setattr(M.BCLearner, "fit", counting_fit)
    experiments.run_experiments(bc_run, ["demos"], ["Hopper-v4"], ["bc"], [1], [0, 1], [1])
    assert fitted == [1]
    csv = (bc_run.run_dir / "demos" / "returns.csv").read_text().splitlines()
    assert len(csv) == 1 + 2  # header + one episode of each seed
    row = next(line for line in (bc_run.run_dir / "demos" / "table.md").read_text().splitlines() if "| bc | 1 |" in line)
    import pandas as pd

    per_seed = pd.read_csv(bc_run.run_dir / "demos" / "returns.csv").groupby("seed")["normalized"].mean()
    assert float(row.split(" | ")[4]) == pytest.approx(float(np.std(per_seed)), abs=1e-3)  # two seeds: their std


def test_resume_refuses_other_settings(bc_run: hconfig.HarnessConfig) -> None:
    other = _config(bc_run.run_dir, method_settings={"bc": dict(n_batches=6, log_interval=1)})
    with pytest.raises(hconfig.RunSettingsError, match="method 'bc'"):
        experiments.run_experiments(other, ["demos"], ["Hopper-v4"], ["bc"], [1], [0], [1])
    other = _config(bc_run.run_dir, eval_episodes=3)
    with pytest.raises(hconfig.RunSettingsError, match="eval_episodes"):
        experiments.run_experiments(other, ["demos"], ["Hopper-v4"], ["bc"], [1], [0], [1])


def test_resume_notices_a_preset_whose_content_changed(tmp_path: Path) -> None:
    config = _config(tmp_path / "run", method_settings={"rmbil": dict(preset="tiny")})
    storage.open_run(config, ["rmbil"])
    stored = tmp_path / "run" / "methods" / "rmbil.json"
    record = json.loads(stored.read_text())
    assert record["preset"] == "tiny" and record["config"]["dynamics_hidden"] == [64, 64]
    record["config"]["solver"] = "rk4" if record["config"]["solver"] != "rk4" else "euler"  # "tiny" meant another thing
    stored.write_text(json.dumps(record))
    with pytest.raises(hconfig.RunSettingsError, match="config"):
        storage.open_run(config, ["rmbil"])


@pytest.mark.parametrize("field", ["generator_weight_decay", "time_unit", "generator_kind"])
def test_resume_compares_a_field_added_later_on_what_it_means(tmp_path: Path, field: str) -> None:
    """A folder written before ``field`` existed, and one written with it at its legacy value, both resume; one written
    with another value does not."""
    config = _config(tmp_path / "run", method_settings={"rmbil": dict(preset="tiny")})
    storage.open_run(config, ["rmbil"])
    stored = tmp_path / "run" / "methods" / "rmbil.json"
    record = json.loads(stored.read_text())
    assert field not in record["config"]  # today's fingerprint leaves the legacy value out
    legacy = M.rmbil._LEGACY[field]
    other = {"generator_weight_decay": 3.0, "time_unit": "sample", "generator_kind": "reachable"}[field]
    for value, resumes in ((legacy, True), (other, False)):
        stored.write_text(json.dumps(dict(record, config=dict(record["config"], **{field: value}))))
        if resumes:
            storage.open_run(config, ["rmbil"])
        else:
            with pytest.raises(hconfig.RunSettingsError, match="config"):
                storage.open_run(config, ["rmbil"])


def test_every_committed_run_folder_lacks_only_fields_with_a_legacy_value() -> None:
    """A config field added since a committed run folder was written must have its ``_LEGACY`` value, or the folder
    refuses to resume with the same settings (as ``zoo_gac_x3`` did before ``generator_kind`` had one)."""
    fields = {f.name for f in dataclasses.fields(RMBILConfig)}
    records = sorted((Path(__file__).resolve().parents[2] / "benchmarks" / "results").glob("*/methods/*.json"))
    stored = [(path, json.loads(path.read_text())) for path in records]
    stored = [(path, record["config"]) for path, record in stored if "config" in record]
    assert stored  # the RMBIL and MBIL records of the committed runs
    for path, config in stored:
        missing = fields - set(config) - set(M.rmbil._LEGACY)
        assert not missing, f"{path} has no {sorted(missing)}: give each a _LEGACY value in benchmarks/methods/rmbil.py"


@pytest.mark.parametrize("same_settings", [True, False])
def test_two_processes_opening_one_run_folder_at_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, same_settings: bool
) -> None:
    """Another process writes a settings record between this one's look and its write (two workers started together
    on disjoint cells): the record is checked as on a resume, not a crash."""
    config = _config(tmp_path / "run")
    other = _config(tmp_path / "run", method_settings={"bc": dict(n_batches=6, log_interval=1)})
    write = storage.write_json_once

    def raced(path: Path, obj: dict) -> None:
        if path.name == "bc.json":  # the other process's record lands first
            write(path, (config if same_settings else other).learner("bc").fingerprint())
        write(path, obj)

    monkeypatch.setattr(storage, "write_json_once", raced)
    if same_settings:
        storage.open_run(config, ["bc"])
    else:
        with pytest.raises(hconfig.RunSettingsError, match="method 'bc'"):
            storage.open_run(config, ["bc"])


def test_saved_policy_reloads_identically(tmp_path: Path) -> None:
    config = _config(tmp_path / "run")
    storage.open_run(config, ["bc"])
    trained, info = cells.ensure_fit(config, "Hopper-v4", "bc", 1, 0)  # the in-memory learner that was just fitted
    reloaded = M.BCLearner.load(cells.fit_dir(config, "Hopper-v4", "bc", 1, 0), "Hopper-v4", info["settings"])
    obs = np.linspace(-1, 1, 11, dtype=np.float32)
    np.testing.assert_array_equal(
        trained.policy.predict(obs, deterministic=True)[0], reloaded.policy.predict(obs, deterministic=True)[0]
    )
    assert trained.policy is not reloaded.policy


# ---------------------------------------------------------------------------------------------------------- DART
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


def test_dart_heldout_split_keeps_dict_observations() -> None:
    from imitation.data import types

    obs = types.DictObs({"observation": np.arange(22.0).reshape(11, 2), "desired_goal": np.zeros((11, 1))})
    traj = types.Trajectory(obs=obs, acts=np.arange(10.0)[:, None], infos=None, terminal=True)
    train, held, acts = dart.split_heldout([traj], 0.2)
    assert isinstance(held, types.DictObs) and held.get("observation")[:, 0].tolist() == [16.0, 18.0]
    assert held.get("observation").dtype == np.float32 and len(train[0].acts) == 8
    _, held, _ = dart.split_heldout([traj] * 5, 0.2)
    assert len(held) == 10


# ---------------------------------------------------------------------------------------------------------- quick tier
@pytest.mark.expensive
def test_quick_tier_produces_every_output(tmp_path: Path) -> None:
    from benchmarks import run

    out = run.main(["--quick", "--out-root", str(tmp_path), "--name", "q", "--no-progress"])
    assert set(out) == {"demos", "robustness", "dynamics"}
    for paths in out.values():
        assert {"csv", "table", "plot"} <= set(paths)
        for path in paths.values():
            assert path.is_file() and path.stat().st_size > 0
    demos_table = out["demos"]["table"].read_text()
    for variant in ("bc", "dart", "gail", "mbil", "rmbil[K=0.1]", "rmbil[K=1]", "rmbil[K=10]"):
        assert f"| {variant} |" in demos_table


def test_the_zoo_runs_in_the_harness(tmp_path: Path) -> None:
    """MountainCar: demonstrations of different lengths, no ``dt`` (one sample is one time unit), a goal that ends the
    episode; DART queries its analytic expert. The fit records how identifiable the action's effect is."""
    from benchmarks import run

    out = run.main(
        ["--quick", "--env", "MountainCarContinuous-v0", "--methods", "bc,dart,rmbil", "--experiment", "demos"]
        + ["--out-root", str(tmp_path), "--name", "z", "--no-progress"]
    )
    table = out["demos"]["table"].read_text()
    for variant in ("bc", "dart", "rmbil[K=0.1]"):
        assert f"| {variant} |" in table
    info = json.loads((tmp_path / "z" / "fits" / "MountainCarContinuous-v0" / "rmbil" / "n1_s0" / "fit.json").read_text())
    assert info["sample_period"] == 1.0 and info["action_excitation"] > 0.1  # stochastic demonstrations


def test_goal_tasks_run_in_the_harness_with_success_rates(tmp_path: Path) -> None:
    """FetchReach: DictObs demonstrations; BC and DART fit the flat ``[observation, desired_goal]`` behind the Dict
    space; every cell records the env's success flag of each episode, and the summary reports its rate."""
    from benchmarks import run
    from sb3_rmbil import goals

    out = run.main(
        ["--quick", "--env", "FetchReach-v2", "--methods", "bc,dart,rmbil", "--experiment", "demos"]
        + ["--out-root", str(tmp_path), "--name", "g", "--no-progress"]
    )
    table = out["demos"]["table"].read_text()
    assert "success rate (worst seed)" in table and out["demos"]["success_plot"].stat().st_size > 0
    run_dir = tmp_path / "g"
    for method in ("bc", "dart", "rmbil"):
        cell = json.loads((run_dir / "demos" / "cells" / "FetchReach-v2" / method / "n1_s0.json").read_text())
        for variant in cell["variants"].values():
            assert len(variant["successes"]) == len(variant["returns"]) > 0
    config = _config(run_dir)
    bc, _ = cells.ensure_fit(config, "FetchReach-v2", "bc", 1, 0)  # loaded from its files
    assert isinstance(bc.policy, goals.GoalConditionedPolicy)
    obs = cells.load_demos("FetchReach-v2", [0])[0].obs[0]
    action, _ = bc.policy.predict({k: np.asarray(v) for k, v in obs.items()}, deterministic=True)
    assert action.shape == (4,)


def test_success_is_the_env_flag_at_the_last_step() -> None:
    from sb3_rmbil import experts

    expert = M.evaluate_episodes(experts.load("FetchReach-v2"), "FetchReach-v2", 4, 0, n_envs=2)
    random = M.evaluate_episodes(M.random_policy("FetchReach-v2", 0), "FetchReach-v2", 4, 0, n_envs=2)
    assert expert["successes"] == [True] * 4 and random["successes"] == [False] * 4
    assert "successes" not in M.evaluate_episodes(experts.load("Pendulum-v1"), "Pendulum-v1", 1, 0)


def test_falls_and_distance_are_recorded_when_termination_is_ignored() -> None:
    """The robustness protocol's episodes run on after a fall: the fall is still recorded, with the distance walked."""
    from sb3_rmbil import experts

    kwargs = dict(ignore_termination=True, max_episode_steps=200, n_envs=2)
    expert = M.evaluate_episodes(experts.load("Hopper-v4"), "Hopper-v4", 4, 0, **kwargs)
    random = M.evaluate_episodes(M.random_policy("Hopper-v4", 0), "Hopper-v4", 4, 0, **kwargs)
    assert expert["lengths"] == random["lengths"] == [200] * 4  # nobody's episode ended at the fall
    assert expert["falls"] == [False] * 4 and random["falls"] == [True] * 4
    assert min(expert["distances"]) > 3.0 > 1.5 > max(abs(d) for d in random["distances"])  # 3.3 m in 1.6 s
    assert "falls" not in M.evaluate_episodes(experts.load("Hopper-v4"), "Hopper-v4", 1, 0)


def test_env_kwargs_reach_the_env() -> None:
    random = M.random_policy("Hopper-v4", 0)
    ends = M.evaluate_episodes(random, "Hopper-v4", 2, 0, max_episode_steps=200, n_envs=2)
    runs_on = M.evaluate_episodes(
        random, "Hopper-v4", 2, 0, max_episode_steps=200, n_envs=2, env_kwargs=dict(terminate_when_unhealthy=False)
    )
    assert max(ends["lengths"]) < 200 and runs_on["lengths"] == [200, 200]
    with pytest.raises(ValueError, match="degrees"):
        M.evaluate_episodes(random, "sb3_rmbil/HopperSlope10-v0", 1, 0, env_kwargs=dict(slope_deg=90.0))


def test_robustness_rows_report_the_share_without_a_fall() -> None:
    from benchmarks.reporting.tables import aggregate, robustness_markdown

    base = dict(env_id="Hopper-v4", terrain="Hopper-v4", method="bc", variant="bc", normalized=0.5, **{"return": 1.0})
    records = [dict(base, seed=s, fell=f, distance=d) for s, f, d in ((0, 1.0, 2.0), (0, 0.0, 4.0), (1, 0.0, 6.0))]
    cells_ = [dict(env_id="Hopper-v4", terrain="Hopper-v4", method="bc", variants={"bc": {}}, fit={})]
    (row,) = aggregate(cells_, records, group=("env_id", "terrain", "variant"))
    assert row["no_fall"] == pytest.approx(2 / 3) and row["distance_mean"] == pytest.approx(4.0)
    table = robustness_markdown([row], {})
    assert "| no fall | distance (m) |" in table and "| 0.67 | 4.0 |" in table


@pytest.mark.parametrize(
    "argv", [["--methods", "bc,gail"], ["--methods", "rmbil", "--experiment", "dynamics"]], ids=["gail", "dynamics"]
)
def test_goal_tasks_refuse_what_the_harness_cannot_run(tmp_path: Path, argv: list[str]) -> None:
    from benchmarks import run

    with pytest.raises(SystemExit):
        run.main(["--quick", "--env", "FetchReach-v2", *argv, "--out-root", str(tmp_path), "--no-progress"])
    assert not any(tmp_path.iterdir())  # refused before any folder or fit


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
    return _config(run_dir, method_settings=settings)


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
    config = _config(tmp_path / "run", method_settings=settings)
    storage.open_run(config, ["mbil"])
    mbil, info = cells.ensure_fit(config, "Hopper-v4", "mbil", 1, 0)
    rmbil, rinfo = cells.ensure_fit(config, "Hopper-v4", "rmbil", 1, 0)  # loaded from its folder
    assert rinfo["member_seeds"] == [0, MEMBER_SEED_STRIDE] == rmbil.model.seeds
    assert [p["member"] for p in rinfo["phases"]] == [0] * 4 + [1] * 4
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
    config = _config(tmp_path / "run", method_settings=settings)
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
    assert [p["member"] for p in info["phases"]] == [1] * 4  # member 0 was loaded, member 1 trained
    assert info["resumed_members"] == [0] and learner.model.resumed == [0]
    assert (final / "fit.json").is_file() and not work.exists()


def test_mbil_refuses_an_rmbil_cell_with_other_members(tmp_path: Path) -> None:
    settings = {"rmbil": dict(overrides=TINY_RMBIL, eval_gains=[0.1], n_members=2), "mbil": dict(overrides=TINY_RMBIL)}
    config = _config(tmp_path / "run", method_settings=settings)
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


def test_gail_budget_flags_reach_the_gail_settings() -> None:
    from benchmarks import run

    args = ["--gail-steps", "200000", "--gail-checkpoint-every", "50000", "--gail-robust-budgets", "100000,200000"]
    parsed = run.build_parser().parse_args(args)
    settings = HARNESS_PRESETS["default"].method_settings(parsed.gail_steps, parsed.gail_checkpoint_every, [100000, 200000])
    assert settings["gail"]["total_timesteps"] == 200000 and settings["gail"]["checkpoint_every"] == 50000
    assert settings["gail"]["robust_budgets"] == [100000, 200000]
    assert parsed.gail_robust_budgets == "100000,200000"
    assert "robust_budgets" not in HARNESS_PRESETS["default"].method_settings()["gail"]


def test_the_default_run_fits_rmbil_and_mbil_as_ensembles_of_three_and_the_quick_tier_one() -> None:
    default, quick = HARNESS_PRESETS["default"].method_settings(), HARNESS_PRESETS["quick"].method_settings()
    assert default["rmbil"]["n_members"] == default["mbil"]["n_members"] == 3
    assert quick["rmbil"]["n_members"] == quick["mbil"]["n_members"] == 1
    assert M.make_learner("rmbil", **default["rmbil"])._member_seeds(2) == [2, 2 + 104729, 2 + 2 * 104729]


def test_dynamics_experiment_checks_only_rmbil_settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    config = _config(tmp_path / "run")
    storage.open_run(config, ["gail"])
    other = _config(tmp_path / "run", method_settings={"gail": dict(total_timesteps=4096)})
    monkeypatch.setattr(experiments, "run_dynamics", lambda *args: {})
    # The dynamics experiment does not use GAIL, so GAIL's other settings are no reason to refuse the run ...
    assert experiments.run_experiments(other, ["dynamics"], ["Hopper-v4"], ["gail"], [1], [0], [1]) == {"dynamics": {}}
    assert (config.run_dir / "methods" / "rmbil.json").is_file()
    # ... but the demos sweep does.
    with pytest.raises(hconfig.RunSettingsError, match="gail"):
        experiments.run_experiments(other, ["demos"], ["Hopper-v4"], ["gail"], [1], [0], [1])


@pytest.mark.parametrize("progress_bar", [False, True])
def test_gail_round_bar_follows_progress_bar(progress_bar: bool, capsys: pytest.CaptureFixture[str]) -> None:

    gail = M.make_learner("gail", **HARNESS_PRESETS["quick"].methods["gail"])
    trajs = cells.load_demos("Hopper-v4", [0], "stochastic", 50)
    gail.fit(trajs, "Hopper-v4", seed=0, progress_bar=progress_bar)
    assert ("round:" in capsys.readouterr().err) == progress_bar  # imitation's per-round bar
