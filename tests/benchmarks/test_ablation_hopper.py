"""The Hopper ablation runner: variant names the CLI can parse, overrides RMBILConfig accepts, cache keys, table."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks.ablations import hopper as A
from sb3_rmbil.presets import RMBILConfig, make_config


@pytest.mark.parametrize("variant", sorted(A.VARIANTS))
def test_variant_names_survive_the_comma_separated_cli(variant: str) -> None:
    assert "," not in variant and "/" not in variant and variant != "bc"


@pytest.mark.parametrize("variant", sorted(A.VARIANTS))
def test_variant_overrides_are_config_fields(variant: str) -> None:
    fields = {f.name for f in dataclasses.fields(RMBILConfig)}
    unknown = set({**A.CONTROLLER, **A.VARIANTS[variant]}) - fields
    assert not unknown, f"{variant}: not RMBILConfig fields: {unknown}"


@pytest.mark.parametrize("variant", sorted(A.VARIANTS))
def test_variants_set_every_option_a_cached_model_may_carry_differently(variant: str) -> None:
    # A cached dynamics fit is loaded with the preset of the day it was saved, so a variant that leaves one of
    # these to the preset silently inherits an old value (this once turned "mbil" into "ac" on some seeds).
    overrides = {**A.CONTROLLER, **A.VARIANTS[variant]}
    for key in ("sigma_x", "action_consistency", "controller_epochs", "robust_epochs"):
        assert key in overrides, f"{variant} leaves {key} to the cached model"
    if overrides["sigma_x"] > 0:
        assert "noise_mode" in overrides, f"{variant} leaves noise_mode to the cached model"


def test_default_variant_is_the_default_preset() -> None:
    default = make_config("default")
    for key, value in A.DEFAULT.items():
        assert getattr(default, key) == value, key
    assert A.VARIANTS["ac+noise0.01"] == A.DEFAULT


def test_dynamics_tag_forks_on_every_dynamics_option() -> None:
    assert A.dynamics_tag(dict(A.DYNAMICS_KEYS)) == "mlp"  # the name of the caches made before the option existed
    tags = {
        A.dynamics_tag({**A.DYNAMICS_KEYS, **{k: v for k, v in A.VARIANTS[name].items() if k in A.DYNAMICS_KEYS}})
        for name in A.VARIANTS
    }
    assert {"mlp", "input_affine", "mlp_wd0.1"} <= tags


def _cell(variant: str, seed: int, returns: list[float], episodes_key: str = "0.1") -> dict:
    return {
        "variant": variant,
        "n_demos": 5,
        "seed": seed,
        "fit_seconds": 10.0,
        "diagnostics": {"implied_action_mse": 0.01, "input_sensitivity_r2": 0.9},
        "returns": {episodes_key: {"raw": returns}, "1.0": {"raw": returns}, "10.0": {"raw": returns}},
    }


def test_table_pools_seeds_and_reports_episode_counts(tmp_path: Path) -> None:
    cells = []
    for seed, returns in enumerate([[1000.0, 2000.0], [3000.0] * 3]):
        path = tmp_path / f"ac_{seed}.json"
        path.write_text(json.dumps(_cell("ac", seed, returns)))
        cells.append(path)
    row = next(line for line in A.table(cells).splitlines() if line.startswith("| ac "))
    cols = [c.strip() for c in row.strip("|").split("|")]
    assert cols[:4] == ["ac", "5", "2", "2/3"]
    assert cols[5] == "2400"  # mean raw return over the 5 pooled episodes


def test_fall_recorder_keeps_the_first_fall_per_episode_and_sub_env() -> None:
    from benchmarks.ablations.robustness import FallRecorder

    recorder = FallRecorder()
    lengths = np.zeros(2, dtype=int)

    def step(i: int, fell: bool, done: bool, x: float = 0.0) -> None:
        lengths[i] += 1
        info = {"x_position": x, **({"termination_ignored": True} if fell else {})}
        recorder({"i": i, "info": info, "done": done, "current_lengths": lengths}, {})
        if done:
            lengths[i] = 0

    step(0, False, False)
    step(1, True, False)  # sub-env 1 falls at its first step ...
    step(0, True, False)  # ... sub-env 0 at its second
    step(0, True, False, x=1.0)  # a later unhealthy step is not a new fall
    step(1, False, True, x=3.0)
    step(0, False, True, x=5.0)
    step(1, False, True, x=7.0)  # sub-env 1's second episode never fell
    assert recorder.first_fall == [1, 2, None]
    assert recorder.distance == [3.0, 5.0, 7.0]
    assert recorder.distance_at_fall == [0.0, 0.0, 7.0]  # x at the fall; the final x when it never fell


def test_robustness_tables_pool_files_and_skip_missing_fall_records() -> None:
    from benchmarks.ablations.robustness import ENVS, falls_table, table

    def result(names: list[str], with_falls: bool) -> dict:
        per_env = {env: [1000.0, 2000.0] for env in ENVS}
        data = {"returns": {"expert": per_env, "random": {env: [0.0] for env in ENVS}, **{n: per_env for n in names}}}
        if with_falls:
            data["first_fall"] = {n: {env: [None, 300] for env in ENVS} for n in names}
            data["distance"] = {n: {env: [20.0, 8.0] for env in ENVS} for n in names}
        return data

    results = [result(["rmbil/seed0", "rmbil/seed1"], False), result(["rmbil/seed0"], True)]
    row = next(line for line in table(results).splitlines() if line.startswith("| rmbil "))
    assert row.split("|")[2].strip() == "3"  # seed 0 of the second file is another fit
    assert "1.00 ± 0.33" in row  # (1000 or 2000 - random 0) / (expert 1500 - 0), pooled
    assert falls_table(results[:1]) == ""
    falls_row = next(line for line in falls_table(results).splitlines() if line.startswith("| rmbil "))
    assert "50% fell, step 300; - / 14.0 m" in falls_row
