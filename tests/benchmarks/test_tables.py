"""Tests of benchmarks/reporting/tables.py: the paired comparison of success rates."""

from __future__ import annotations

import math

import pytest

from benchmarks.reporting import tables


def _records(variant: str, successes: list[bool], length: int = 50, seed: int = 0) -> list[dict]:
    return [
        dict(env_id="E-v0", n_demos=5, variant=variant, seed=seed, eval_seed=1000, episode=i, length=length, success=s)
        for i, s in enumerate(successes)
    ]


def test_mcnemar_p_is_the_exact_two_sided_binomial_test():
    assert tables.mcnemar_p(0, 0) == 1.0
    assert tables.mcnemar_p(3, 3) == 1.0
    assert tables.mcnemar_p(0, 5) == pytest.approx(2 / 32)
    assert tables.mcnemar_p(1, 9) == pytest.approx(2 * (1 + 10) / 1024)
    assert tables.mcnemar_p(9, 1) == tables.mcnemar_p(1, 9)


def test_paired_success_rows_count_the_episodes_only_one_side_wins():
    records = _records("bc", [True, True, False, False]) + _records("rmbil", [True, False, True, True])
    (row,) = tables.paired_success_rows(records)
    assert row["variant"] == "rmbil" and row["baseline"] == "bc" and row["n_pairs"] == 4
    assert (row["successes"], row["baseline_successes"]) == (3, 2)
    assert (row["only_variant"], row["only_baseline"]) == (2, 1)
    assert math.isclose(row["p_value"], tables.mcnemar_p(2, 1))
    assert "| E-v0 | 5 | rmbil | bc | 4 | 3 / 2 | 2 | 1 | 1.00 |" in tables.paired_success_markdown([row])


def test_paired_success_rows_pair_only_the_same_seed_and_fixed_length_episodes():
    bc = _records("bc", [True, False], seed=0)
    other_seed = _records("rmbil", [True, True], seed=1)
    assert tables.paired_success_rows(bc + other_seed) == []
    varying = _records("rmbil", [True, True], length=30)
    assert tables.paired_success_rows(bc + varying) == []
    assert tables.paired_success_rows(_records("rmbil", [True])) == []  # no baseline
