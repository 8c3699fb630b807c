"""The height-observation study rates a run's fits and the expert with both observations on every terrain, and
refuses to overwrite its outputs or to run on an env without terrains."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks import experiments
from benchmarks.ablations import height_obs
from benchmarks.harness import config as hconfig
from benchmarks.harness.presets import HARNESS_PRESETS
from tests.benchmarks.test_seed_failure import _tiny_run


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    return _tiny_run(tmp_path_factory.mktemp("height_obs") / "run", [0])


def test_every_policy_on_every_terrain_with_both_observations(tiny_run: Path) -> None:
    result = height_obs.study(tiny_run, "Hopper-v4", 1, episodes=1, steps=20)
    keys = {(r["terrain"], r["policy"], r["relative_height"]) for r in result["rows"]}
    terrains = {"sb3_rmbil/HopperUneven-v0", "sb3_rmbil/HopperSlope05-v0", "sb3_rmbil/HopperSlope10-v0"}
    assert keys == {(t, p, rel) for t in terrains for p in ("expert", "rmbil s0") for rel in (False, True)}
    assert all(0.0 <= r["no_fall"] <= 1.0 and r["distance"] == r["distance"] for r in result["rows"])
    table = height_obs.to_markdown(result)
    assert table.count("| sb3_rmbil/") == 6 and "height above the ground" in table


def test_cli_refuses_to_overwrite_and_envs_without_terrains(tiny_run: Path, tmp_path: Path) -> None:
    (tmp_path / "height_obs_Hopper-v4_n1.md").write_text("mine")
    with pytest.raises(SystemExit, match="exists"):
        height_obs.main(["--run", str(tiny_run), "--demos", "1", "--out", str(tmp_path)])
    assert (tmp_path / "height_obs_Hopper-v4_n1.md").read_text() == "mine"
    with pytest.raises(SystemExit, match="no sb3_rmbil terrains"):
        height_obs.study(tiny_run, "HalfCheetah-v4", 1, episodes=1, steps=20)
    with pytest.raises(SystemExit):
        height_obs.main(["--run", str(tiny_run), "--demos", "1", "--episodes", "0", "--out", str(tmp_path / "x")])


def test_another_methods_fits_are_rated_and_named_by_it(tmp_path: Path) -> None:
    config = hconfig.HarnessConfig(
        run_dir=tmp_path / "run",
        method_settings={"bc": HARNESS_PRESETS["quick"].methods["bc"]},
        eval_episodes=1,
        max_demo_steps=50,
        eval_envs=1,
        progress=False,
    )
    experiments.run_experiments(config, ["demos"], ["Hopper-v4"], ["bc"], [1], [3], [1])
    with pytest.raises(SystemExit, match="no finished fit"):  # the run has no rmbil fits
        height_obs.study(config.run_dir, "Hopper-v4", 1, episodes=1, steps=5)
    height_obs.main(["--run", str(config.run_dir), "--demos", "1", "--episodes", "1", "--steps", "5", "--method", "bc"])
    written = config.run_dir / "height_obs_Hopper-v4_n1_bc.json"
    result = json.loads(written.read_text())
    assert result["method"] == "bc" and {r["policy"] for r in result["rows"]} == {"expert", "bc s3"}
