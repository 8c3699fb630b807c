"""The seed-failure analysis runs end to end on a tiny run folder and refuses to overwrite its outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import experiments
from benchmarks.ablations import seed_failure
from benchmarks.harness import config as hconfig
from benchmarks.seeds import MEMBER_SEED_STRIDE
from sb3_rmbil import demos
from tests.harness_settings import TINY_RMBIL


def _tiny_run(run_dir: Path, seeds: list[int], overrides: dict = TINY_RMBIL, method: str = "rmbil", **settings) -> Path:
    """A run folder with the one-demonstration ``method`` cells of ``seeds`` (tiny fits, one episode each)."""
    config = hconfig.HarnessConfig(
        run_dir=run_dir,
        method_settings={method: dict(overrides=overrides, eval_gains=[0.1], **settings)},
        eval_episodes=1,
        max_demo_steps=50,
        eval_envs=1,
        progress=False,
    )
    experiments.run_experiments(config, ["demos"], ["Hopper-v4"], [method], [1], seeds, [1])
    return run_dir


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    return _tiny_run(tmp_path_factory.mktemp("seed_failure") / "run", [0, 1])


def test_analysis_reports_every_fit_and_every_ensemble(tiny_run: Path) -> None:
    result = seed_failure.analyse(tiny_run, "Hopper-v4", 1, episodes=1, real_episodes=1, steps=5)
    assert sorted(result["fits"]) == ["n1_s0", "n1_s1"]
    row = result["fits"]["n1_s0"]
    assert set(row["other_models_steps_on_data"]) == {"n1_s1"}
    assert 0.0 <= row["offline"]["own_model_steps_on_data"] <= 1.0
    assert row["real"]["first_step_off_data"] <= row["real"]["episode_length"]
    assert list(result["ensembles"]) == ["n1_s0+n1_s1"]
    table = seed_failure.to_markdown(result)
    assert "| n1_s1 |" in table and "| n1_s0+n1_s1 |" in table


def test_cli_refuses_to_overwrite(tiny_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "seed_failure_Hopper-v4_n1.md").write_text("mine")
    with pytest.raises(SystemExit, match="exists"):
        seed_failure.main(["--run", str(tiny_run), "--demos", "1", "--out", str(out)])
    assert (out / "seed_failure_Hopper-v4_n1.md").read_text() == "mine"
    assert not (out / "seed_failure_Hopper-v4_n1.json").exists()
    with pytest.raises(SystemExit, match="no finished fit"):
        seed_failure.analyse(tiny_run, "Hopper-v4", 7)
    json.dumps(seed_failure.analyse(tiny_run, "Hopper-v4", 1, episodes=1, real_episodes=1, steps=3))  # JSON-able


def test_members_mode_rates_each_member_of_ensemble_fits(tmp_path_factory) -> None:
    run_dir = _tiny_run(tmp_path_factory.mktemp("members") / "run", [0], n_members=2)
    seed_failure.main(["--run", str(run_dir), "--demos", "1", "--members", "--episodes", "1"])
    result = json.loads((run_dir / "ensemble_members_Hopper-v4_n1.json").read_text())
    assert list(result["cells"]["n1_s0"]["members"]) == ["0", str(MEMBER_SEED_STRIDE)]
    assert "| n1_s0 |" in (run_dir / "ensemble_members_Hopper-v4_n1.md").read_text()


def test_members_mode_rates_the_members_of_mbil_ensembles_with_method_mbil(tmp_path_factory) -> None:
    run_dir = _tiny_run(tmp_path_factory.mktemp("mbil") / "run", [0], method="mbil", n_members=2, reuse_dynamics=False)
    with pytest.raises(SystemExit, match="pass --members too"):
        seed_failure.main(["--run", str(run_dir), "--demos", "1", "--method", "mbil"])
    with pytest.raises(SystemExit, match="no finished fit"):  # the run holds no rmbil fits
        seed_failure.main(["--run", str(run_dir), "--demos", "1", "--members", "--episodes", "1"])
    seed_failure.main(["--run", str(run_dir), "--demos", "1", "--members", "--method", "mbil", "--episodes", "1"])
    result = json.loads((run_dir / "ensemble_members_mbil_Hopper-v4_n1.json").read_text())
    assert result["method"] == "mbil" and list(result["cells"]["n1_s0"]["members"]) == ["0", str(MEMBER_SEED_STRIDE)]
    assert (run_dir / "ensemble_members_mbil_Hopper-v4_n1.md").read_text().startswith("# Members of the MBIL ensembles")


def test_singles_rate_each_fit_beside_its_harness_return(tiny_run: Path, tmp_path: Path) -> None:
    seed_failure.main(["--run", str(tiny_run), "--demos", "1", "--episodes", "1", "--singles", "--out", str(tmp_path)])
    result = json.loads((tmp_path / "single_fits_Hopper-v4_n1.json").read_text())
    cell = json.loads((tiny_run / "demos" / "cells" / "Hopper-v4" / "rmbil" / "n1_s0.json").read_text())
    harness = next(iter(cell["variants"].values()))["returns"]
    assert result["fits"]["n1_s0"]["harness"] == pytest.approx(float(np.mean(demos.normalize_return("Hopper-v4", harness))))
    assert "| n1_s0 |" in (tmp_path / "single_fits_Hopper-v4_n1.md").read_text()


def test_generators_mode_rates_each_cvae_of_single_fits(tmp_path_factory, tiny_run: Path) -> None:
    run_dir = _tiny_run(tmp_path_factory.mktemp("generators") / "run", [0], {**TINY_RMBIL, "generator_members": 2})
    seed_failure.main(["--run", str(run_dir), "--demos", "1", "--generators", "--episodes", "1"])
    row = json.loads((run_dir / "generator_members_Hopper-v4_n1.json").read_text())["cells"]["n1_s0"]
    assert len(row["members"]) == 2 and 0.0 <= row["mean_reference"] <= 1.5
    assert "| n1_s0 |" in (run_dir / "generator_members_Hopper-v4_n1.md").read_text()
    with pytest.raises(SystemExit, match="one CVAE"):
        seed_failure.generator_members(tiny_run, "Hopper-v4", 1, episodes=1)
    with pytest.raises(SystemExit, match="at most one"):
        seed_failure.main(["--run", str(run_dir), "--demos", "1", "--generators", "--members", "--out", str(run_dir / "x")])
