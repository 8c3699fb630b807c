"""The gain study loads a run's fits, repeats the cell's harness return with the error loop, rates the trajectory
loop and the terrains, and refuses to overwrite its outputs or to take unknown loops."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from benchmarks.ablations import gains
from benchmarks.harness.storage import env_tag
from tests.benchmarks.test_seed_failure import _tiny_run


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    return _tiny_run(tmp_path_factory.mktemp("gains") / "run", [0])


def test_error_loop_at_the_cells_gain_repeats_the_harness_return(tiny_run: Path) -> None:
    result = gains.study(tiny_run, "Hopper-v4", 1, [0.1, 10.0], ["error", "trajectory"], 1, terrains=False, steps=20)
    rated = {(r["loop"], r["gain"]): r for r in result["rows"] if "loop" in r}
    assert sorted(rated) == [("error", 0.1), ("error", 10.0), ("trajectory", 0.1), ("trajectory", 10.0)]
    harness = next(r["harness"] for r in result["rows"] if "harness" in r)
    assert rated["error", 0.1]["normalized"] == pytest.approx(harness["rmbil"], abs=1e-9)
    assert "| trajectory | 10 |" in gains.to_markdown(result)


def test_terrains_report_falls_and_distance(tiny_run: Path) -> None:
    result = gains.study(tiny_run, "Hopper-v4", 1, [1.0], ["trajectory"], 1, terrains=True, steps=20)
    terrain = [r for r in result["rows"] if r.get("env", "").startswith("sb3_rmbil/")]
    assert {r["env"] for r in terrain} == {
        "sb3_rmbil/HopperUneven-v0",
        "sb3_rmbil/HopperSlope05-v0",
        "sb3_rmbil/HopperSlope10-v0",
    }
    assert all(r["mean_length"] == 20 and 0.0 <= r["no_fall"] <= 1.0 and r["distance"] == r["distance"] for r in terrain)
    assert "no fall" in gains.to_markdown(result)


def _reference_cell(run: Path, terrain: str, which: str, mean: float, steps: int) -> None:
    path = run / "robustness" / "cells" / env_tag(terrain) / f"_{which}" / "ref.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(dict(episode_steps=steps, variants={which: dict(returns=[mean - 1.0, mean + 1.0])})))


def test_terrains_are_normalized_with_the_runs_own_terrain_references(tiny_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    _reference_cell(run, "sb3_rmbil/HopperUneven-v0", "expert", 300.0, 20)
    _reference_cell(run, "sb3_rmbil/HopperUneven-v0", "random", 100.0, 20)
    _reference_cell(run, "sb3_rmbil/HopperSlope05-v0", "expert", 300.0, 1000)  # other episodes: not a reference
    _reference_cell(run, "sb3_rmbil/HopperSlope05-v0", "random", 100.0, 1000)
    result = gains.study(run, "Hopper-v4", 1, [1.0], ["trajectory"], 1, terrains=True, steps=20)
    rows = {r["env"]: r for r in result["rows"] if "loop" in r}
    uneven = rows["sb3_rmbil/HopperUneven-v0"]
    assert uneven["terrain_normalized"] == pytest.approx((uneven["mean_return"] - 100.0) / 200.0)
    assert "terrain_normalized" not in rows["sb3_rmbil/HopperSlope05-v0"]
    assert "terrain_normalized" not in rows["Hopper-v4"]
    table = gains.to_markdown(result)
    uneven_part = table.split("## sb3_rmbil/HopperUneven-v0")[1].split("##")[0]
    assert "measured on this terrain" in uneven_part and f"{uneven['terrain_normalized']:.3f}" in uneven_part
    assert "no robustness references" in table.split("## sb3_rmbil/HopperSlope05-v0")[1].split("##")[0]


def test_cli_refuses_to_overwrite_and_checks_its_flags(tiny_run: Path, tmp_path: Path) -> None:
    (tmp_path / "gains_Hopper-v4_n1.md").write_text("mine")
    with pytest.raises(SystemExit, match="exists"):
        gains.main(["--run", str(tiny_run), "--demos", "1", "--out", str(tmp_path)])
    assert (tmp_path / "gains_Hopper-v4_n1.md").read_text() == "mine"
    with pytest.raises(SystemExit):
        gains.main(["--run", str(tiny_run), "--demos", "1", "--loops", "feedforward", "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="no finished fit with 7"):
        gains.main(["--run", str(tiny_run), "--demos", "7", "--out", str(tmp_path / "y")])
