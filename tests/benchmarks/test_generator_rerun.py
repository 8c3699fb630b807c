"""The CVAE phase re-run on a run's single fits: control and variant from the same initial weights, rated on the
cell's evaluation stream; outputs never overwritten, ensembles refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.ablations import generator_rerun
from tests.benchmarks.test_seed_failure import _tiny_run


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    return _tiny_run(tmp_path_factory.mktemp("rerun") / "run", [0], n_members=1)


def test_control_and_variant_share_the_fit_and_differ_by_the_setting(tiny_run: Path, tmp_path: Path) -> None:
    argv = ["--run", str(tiny_run), "--env", "Hopper-v4", "--demos", "1", "--out", str(tmp_path)]
    argv += ["--set", "generator_action_consistency=10", "--name", "gac"]
    generator_rerun.main(argv)
    row = json.loads((tmp_path / "generator_rerun_Hopper-v4_n1_gac.json").read_text())["rows"][0]
    assert row["seed"] == 0 and set(row["harness"]) == {"rmbil"}
    assert row["control"]["normalized"] != row["variant"]["normalized"]
    again = generator_rerun.study(tiny_run, "Hopper-v4", 1, {}, None)["rows"][0]  # same weights and batches
    assert again["control"]["normalized"] == again["variant"]["normalized"] == row["control"]["normalized"]
    assert "| mean |" in (tmp_path / "generator_rerun_Hopper-v4_n1_gac.md").read_text()
    with pytest.raises(SystemExit, match="exists"):
        generator_rerun.main(argv)
    with pytest.raises(SystemExit):
        generator_rerun.main(["--run", str(tiny_run), "--env", "Hopper-v4", "--demos", "1", "--name", "none"])


def test_an_ensemble_is_refused(tmp_path: Path) -> None:
    run = _tiny_run(tmp_path / "run", [0], n_members=2)
    with pytest.raises(SystemExit, match="ensemble"):
        generator_rerun.study(run, "Hopper-v4", 1, {"generator_action_consistency": 1.0}, None)
