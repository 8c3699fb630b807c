"""``python -m benchmarks.speed fit``: one run prints BC's and RMBIL's fit times, their ratio, the returns, the
pendulum's times and the share of peak, and writes them as JSON without overwriting a file."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from benchmarks import speed


def test_fit_subcommand_reports_every_number(tmp_path: Path, monkeypatch, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fit.json"
    monkeypatch.setattr(sys, "argv", ["speed", "fit", "--quick", "--threads", "1", "--json", str(out)])
    speed.main()
    printed = capsys.readouterr().out
    assert "Hopper-v4, 2 demos: BC (1 policies) fit" in printed and "2-state pendulum: BC" in printed
    assert "share of peak" in printed
    report = json.loads(out.read_text())
    for task in ("hopper", "pendulum"):
        assert report[f"{task}_bc_fit_s"] > 0 and report[f"{task}_rmbil_fit_s"] > 0
        assert report[f"{task}_ratio"] == pytest.approx(report[f"{task}_rmbil_fit_s"] / report[f"{task}_bc_fit_s"])
        assert set(report[f"{task}_rmbil_phases"]) == {"dynamics", "controller", "robust", "generator"}
    assert set(report["step_share_of_peak"]) == {"dynamics", "controller", "robust"}
    with pytest.raises(SystemExit) as exit_info:  # a result file is never overwritten, and nothing runs first
        speed.main()
    assert exit_info.value.code == 2 and "never overwritten" in capsys.readouterr().err


def test_fit_subcommand_times_ensembles_of_both(tmp_path: Path, monkeypatch, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fit.json"
    argv = ["speed", "fit", "--quick", "--threads", "1", "--bc-members", "2", "--rmbil-members", "2", "--json", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    speed.main()
    assert "BC (2 policies) fit" in capsys.readouterr().out
    report = json.loads(out.read_text())
    assert report["bc_members"] == 2 and report["rmbil_members"] == 2 and report["hopper_rmbil_fit_s"] > 0
