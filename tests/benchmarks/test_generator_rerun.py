"""The CVAE phase re-run on a run's fits: control and variant from the same initial weights, rated on the cell's
evaluation stream; an ensemble member by member; outputs never overwritten."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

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


def test_an_ensemble_is_re_run_member_by_member(tmp_path: Path) -> None:
    from benchmarks.ablations import stored_fits
    from benchmarks.harness.cells import load_demos
    from sb3_rmbil import RMBILEnsemble
    from sb3_rmbil.generator import CVAEEnsemble

    run = _tiny_run(tmp_path / "run", [0], n_members=2)
    row = generator_rerun.study(run, "Hopper-v4", 1, {}, None)["rows"][0]
    assert row["control"]["normalized"] == row["variant"]["normalized"]  # each member seeded by its own seed
    folder = stored_fits(run, "Hopper-v4", 1)[0]
    fit = json.loads((folder / "fit.json").read_text())
    trajs = load_demos("Hopper-v4", fit["demo_indices"], fit["demo_kind"], fit["max_demo_steps"])
    model, seconds = generator_rerun.rerun(folder, fit, trajs, {"generator_members": 2}, 0)
    assert isinstance(model, RMBILEnsemble) and model.seeds == fit["member_seeds"] and seconds > 0
    assert all(isinstance(m.generator, CVAEEnsemble) and m.config.generator_members == 2 for m in model.members)
    stored = RMBILEnsemble.load(folder / "rmbil.zip")
    for new, old in zip(model.members, stored.members, strict=True):  # the Neural ODE and controller are kept
        for a, b in zip(new.dynamics.parameters(), old.dynamics.parameters(), strict=True):
            assert torch.equal(a, b)
