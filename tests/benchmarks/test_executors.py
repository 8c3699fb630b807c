"""The Ray executor gives the serial run's per-episode returns, with the same resume rules."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks import run

pytest.importorskip("ray")

ARGS = ["--quick", "--methods", "bc,rmbil,mbil", "--experiment", "demos,robustness", "--no-progress"]


def test_ray_quick_tier_matches_serial(tmp_path: Path) -> None:
    import ray

    serial = run.main([*ARGS, "--out-root", str(tmp_path), "--name", "serial"])
    try:
        on_ray = run.main([*ARGS, "--out-root", str(tmp_path), "--name", "ray", "--executor", "ray", "--workers", "2"])
        for experiment in ("demos", "robustness"):
            assert on_ray[experiment]["csv"].read_text() == serial[experiment]["csv"].read_text()
        # A resumed run on Ray adds nothing and rewrites nothing.
        cells = sorted((tmp_path / "ray").glob("*/cells/**/*.json"))
        stamps = [p.stat().st_mtime_ns for p in cells]
        run.main([*ARGS, "--out-root", str(tmp_path), "--name", "ray", "--executor", "ray", "--workers", "2"])
        assert [p.stat().st_mtime_ns for p in cells] == stamps
    finally:
        ray.shutdown()
