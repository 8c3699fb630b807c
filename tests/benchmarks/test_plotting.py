"""Tests of benchmarks/reporting/plotting.py."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from benchmarks.reporting import plotting


def _row(variant: str, n: int, mean: float) -> dict:
    return dict(env_id="E-v0", variant=variant, n_demos=n, success_mean=mean, success_seed_std=0.1)


def test_demos_series_leaves_a_gap_where_a_variant_has_no_cell():
    rows = [_row("rmbil", 50, 0.5), _row("rmbil", 5, 0.1)]
    x, y, err = plotting.demos_series(rows, [5, 20, 50], "success_mean", "success_seed_std")
    np.testing.assert_array_equal(x, [5, 20, 50])
    assert y[0] == 0.1 and y[2] == 0.5 and np.isnan(y[1])
    assert np.isnan(err[1]) and err[0] == 0.1


def test_demos_series_refuses_two_rows_at_one_count_and_counts_off_the_panel():
    with pytest.raises(ValueError, match="share a number of demonstrations"):
        plotting.demos_series([_row("bc", 5, 0.1), _row("bc", 5, 0.2)], [5], "success_mean", "success_seed_std")
    with pytest.raises(ValueError, match="not all among the panel"):
        plotting.demos_series([_row("bc", 7, 0.1)], [5], "success_mean", "success_seed_std")


def test_plot_demos_does_not_join_cells_across_a_missing_count(tmp_path, monkeypatch):
    drawn = {}
    original = plt.Axes.errorbar

    def spy(ax, x, y, *args, label=None, **kwargs):
        drawn[label] = np.asarray(y, dtype=float)
        return original(ax, x, y, *args, label=label, **kwargs)

    monkeypatch.setattr(plt.Axes, "errorbar", spy)
    rows = [_row("rmbil", 5, 0.1), _row("rmbil", 50, 0.5)] + [_row("bc", n, 0.3) for n in (5, 20, 50)]
    path = tmp_path / "success.png"
    plotting.plot_demos(rows, path, metric="success")
    assert path.stat().st_size > 0
    assert np.isnan(drawn["rmbil"][1]) and not np.isnan(drawn["bc"]).any()
