"""The gain study loads a run's fits, repeats the cell's harness return with the error loop, rates the trajectory
loop and the terrains, and refuses to overwrite its outputs or to take unknown loops."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.ablations import gains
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


def test_cli_refuses_to_overwrite_and_checks_its_flags(tiny_run: Path, tmp_path: Path) -> None:
    (tmp_path / "gains_Hopper-v4_n1.md").write_text("mine")
    with pytest.raises(SystemExit, match="exists"):
        gains.main(["--run", str(tiny_run), "--demos", "1", "--out", str(tmp_path)])
    assert (tmp_path / "gains_Hopper-v4_n1.md").read_text() == "mine"
    with pytest.raises(SystemExit):
        gains.main(["--run", str(tiny_run), "--demos", "1", "--loops", "feedforward", "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="no finished fit with 7"):
        gains.main(["--run", str(tiny_run), "--demos", "7", "--out", str(tmp_path / "y")])
