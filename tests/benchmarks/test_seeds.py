"""The seed streams of benchmarks.seeds are disjoint, and the harness evaluates on them."""

from __future__ import annotations

import pytest

from benchmarks import seeds


def test_streams_are_disjoint() -> None:
    seeds.check_disjoint(training_seeds=10, episodes=50)


def test_check_disjoint_can_fail(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(seeds, "ROBUST_EVAL_SEED", seeds.DEMOS_EVAL_SEED + 10)
    with pytest.raises(AssertionError, match="robustness"):
        seeds.check_disjoint(training_seeds=2, episodes=50)


def test_the_old_ablation_stream_overlapped_the_references() -> None:
    # 10_000 + seed (the ablation runners' former stream) starts where the shipped reference returns did.
    assert 10_000 + 0 == seeds.REFERENCE_EVAL_SEED
    assert seeds.eval_seed(seeds.DEMOS_EVAL_SEED, 0) != seeds.REFERENCE_EVAL_SEED
