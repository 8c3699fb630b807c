"""``python -m benchmarks.run``: usage errors are one line and exit status 2, before any work starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks import run


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--methods", "bc,nope"], "Unknown method 'nope'"),
        (["--demos", "1,five"], "comma-separated integers"),
        (["--experiment", "fig5"], "Unknown experiment 'fig5'"),
        (["--env", "NoSuchEnv-v0"], "No shipped demonstrations"),
        (["--demos", "51", "--methods", "bc"], "must be in [1, 50]"),
        (["--set", "bc.n_memberz=5"], "bc has no setting 'n_memberz'"),
        (["--set", "rmbil.solverr=euler"], "Unknown RMBIL hyperparameter"),
        (["--set", "bc"], "METHOD.KEY=VALUE"),
        (["--set", "rmbil.preset=fastt"], "Unknown preset 'fastt'"),
        (["--seeds", "2", "--seed-list", "1"], "not both"),
        (["--seed-list", "1,1"], "distinct seeds >= 0"),
    ],
)
def test_usage_errors_exit_2(args, message, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        run.main([*args, "--out-root", str(tmp_path), "--name", "r", "--no-progress"])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not any((tmp_path / "r").glob("**/*.json"))  # nothing was started


def test_set_overrides_a_learner_setting_and_an_rmbil_field() -> None:
    settings = run.apply_overrides(
        {"bc": {}, "rmbil": {"overrides": {}}},
        ["bc.n_members=3", "rmbil.solver=euler", "rmbil.preset=rk4", "rmbil.n_members=3"],
    )
    assert settings["bc"]["n_members"] == 3 and settings["rmbil"]["overrides"]["solver"] == "euler"
    assert settings["rmbil"]["preset"] == "rk4" and settings["rmbil"]["n_members"] == 3
    assert "n_members" not in settings["rmbil"]["overrides"]


def test_seed_list_picks_training_seeds_and_seeds_counts_them() -> None:
    assert run.training_seeds(None, "2", default=3) == [2]
    assert run.training_seeds(None, "4,1", default=3) == [4, 1]
    assert run.training_seeds(2, None, default=3) == [0, 1]
    assert run.training_seeds(None, None, default=3) == [0, 1, 2]
    with pytest.raises(ValueError, match="distinct"):
        run.training_seeds(None, "-1", default=3)
