"""The goal-task tuning cells: settings as the goal runs use them, tuning seeds only, cells written once."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.ablations import goal_tuning


def test_settings_start_from_the_goal_runs_and_route_preset_fields_to_overrides() -> None:
    settings = goal_tuning.learner_settings("rmbil", ["generator_noise=0.3", "eval_gains=[1.0]"])
    assert settings == dict(n_members=1, eval_gains=[1.0], overrides=dict(generator_noise=0.3))
    assert goal_tuning.learner_settings("bc", ["n_members=1"]) == dict(n_members=1)
    with pytest.raises(ValueError, match="no setting"):
        goal_tuning.learner_settings("bc", ["generator_noise=0.3"])


def test_a_cell_is_rated_on_the_tuning_stream_and_never_rewritten(tmp_path: Path) -> None:
    argv = ["--env", "FetchReach-v2", "--method", "bc", "--demos", "2", "--seeds", "100", "--episodes", "2"]
    argv += ["--set", "n_batches=2", "--set", "n_members=1", "--name", "tiny", "--out", str(tmp_path)]
    goal_tuning.main(argv)
    path = tmp_path / "FetchReach-v2" / "tiny" / "n2_s100.json"
    record = json.loads(path.read_text())
    assert record["eval_seed"] == 4_100_000 and len(record["successes"]) == 2 and "success_rate" in record
    stamp = path.stat().st_mtime_ns
    goal_tuning.main(argv)  # finished: skipped
    assert path.stat().st_mtime_ns == stamp
    with pytest.raises(SystemExit):
        goal_tuning.main([*argv[:6], "0", *argv[7:]])  # a harness training seed


def test_an_rmbil_cell_records_its_phases(tmp_path: Path) -> None:
    argv = ["--env", "FetchReach-v2", "--method", "rmbil", "--demos", "2", "--seeds", "100", "--episodes", "1"]
    argv += ["--set", "preset=tiny", "--set", "windows_per_epoch=256", "--name", "tiny", "--out", str(tmp_path)]
    goal_tuning.main(argv)
    record = json.loads((tmp_path / "FetchReach-v2" / "tiny" / "n2_s100.json").read_text())
    phases = {p["phase"]: p for p in record["phases"]}
    assert set(phases) == {"dynamics", "controller", "robust", "generator"}
    assert all(p["epochs"] >= 1 and p["loss"] == p["loss"] for p in phases.values())  # trained, a loss that is not NaN
