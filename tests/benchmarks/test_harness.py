"""The benchmark harness: method registry, resumable write-once cells, output files, the quick tier, goal tasks."""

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
from sb3_rmbil.presets import RMBILConfig
from tests.harness_settings import harness_config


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
        experiments.run_experiments(harness_config(tmp_path / "r"), ["fig5"], ["Hopper-v4"], ["bc"], [1], [0], [1])


def test_env_without_demonstrations_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="shipped"):
        experiments.run_experiments(harness_config(tmp_path / "r"), ["demos"], ["NoSuchEnv-v0"], ["bc"], [1], [0], [1])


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
    config = harness_config(tmp_path_factory.mktemp("bench") / "run")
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
    other = harness_config(bc_run.run_dir, method_settings={"bc": dict(n_batches=6, log_interval=1)})
    with pytest.raises(hconfig.RunSettingsError, match="method 'bc'"):
        experiments.run_experiments(other, ["demos"], ["Hopper-v4"], ["bc"], [1], [0], [1])
    other = harness_config(bc_run.run_dir, eval_episodes=3)
    with pytest.raises(hconfig.RunSettingsError, match="eval_episodes"):
        experiments.run_experiments(other, ["demos"], ["Hopper-v4"], ["bc"], [1], [0], [1])


def test_resume_notices_a_preset_whose_content_changed(tmp_path: Path) -> None:
    config = harness_config(tmp_path / "run", method_settings={"rmbil": dict(preset="tiny")})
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
    config = harness_config(tmp_path / "run", method_settings={"rmbil": dict(preset="tiny")})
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
    config = harness_config(tmp_path / "run")
    other = harness_config(tmp_path / "run", method_settings={"bc": dict(n_batches=6, log_interval=1)})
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
    config = harness_config(tmp_path / "run")
    storage.open_run(config, ["bc"])
    trained, info = cells.ensure_fit(config, "Hopper-v4", "bc", 1, 0)  # the in-memory learner that was just fitted
    reloaded = M.BCLearner.load(cells.fit_dir(config, "Hopper-v4", "bc", 1, 0), "Hopper-v4", info["settings"])
    obs = np.linspace(-1, 1, 11, dtype=np.float32)
    np.testing.assert_array_equal(
        trained.policy.predict(obs, deterministic=True)[0], reloaded.policy.predict(obs, deterministic=True)[0]
    )
    assert trained.policy is not reloaded.policy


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
    config = harness_config(run_dir)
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
    config = harness_config(tmp_path / "run")
    storage.open_run(config, ["gail"])
    other = harness_config(tmp_path / "run", method_settings={"gail": dict(total_timesteps=4096)})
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
