"""The main job's command line (``python -m sb3_rmbil``): bad input fails in one line, before any training."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from sb3_rmbil import cli
from sb3_rmbil.presets import SamplePeriodWarning


def _fails(argv: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setattr(cli.RMBIL, "learn", lambda *a, **k: pytest.fail("trained despite bad input"))
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_existing_out_fails_before_training(tmp_path: Path, capsys, monkeypatch) -> None:
    out = tmp_path / "model.zip"
    out.write_bytes(b"the user's file")
    assert "exists" in _fails(["--out", str(out)], capsys, monkeypatch)
    assert out.read_bytes() == b"the user's file"
    (tmp_path / "bare.zip").write_bytes(b"x")  # save() appends .zip to a path without a suffix
    assert "exists" in _fails(["--out", str(tmp_path / "bare")], capsys, monkeypatch)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "horizon"], "key=value"),
        (["--set", "horizn=5"], "Unknown RMBIL hyperparameter"),
        (["--set", "gain=-1"], "gain"),
        (["--env", "NoSuchEnv-v0"], "NoSuchEnv"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, message, tmp_path: Path, capsys, monkeypatch) -> None:
    assert message in _fails([*args, "--out", str(tmp_path / "m.zip")], capsys, monkeypatch)


def test_a_zoo_task_without_a_sample_period_runs(tmp_path: Path, capsys) -> None:
    """MountainCar has no ``dt``: one sample is one time unit, passed as such (no warning); its demonstrations come
    from the zoo's expert."""
    out = tmp_path / "mc.zip"
    with warnings.catch_warnings():
        warnings.simplefilter("error", SamplePeriodWarning)
        cli.main(
            ["--env", "MountainCarContinuous-v0", "--preset", "tiny", "--n-demos", "2", "--eval-episodes", "1"]
            + ["--out", str(out), "--no-progress"]
        )
    assert out.is_file() and "env MountainCarContinuous-v0: 2 demonstrations" in capsys.readouterr().out
