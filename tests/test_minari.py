"""Minari datasets: the shipped demonstrations round-trip exactly, nothing is overwritten, RMBIL trains from one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sb3_rmbil import RMBIL, demos

pytest.importorskip("minari")


@pytest.fixture(autouse=True)
def _datasets_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))


def test_round_trip_is_exact() -> None:
    trajs = demos.load("Hopper-v4", 3)
    demos.to_minari(trajs, "Hopper-v4", "hopper-roundtrip-v0")
    back = demos.from_minari("hopper-roundtrip-v0")
    assert len(back) == len(trajs)
    for a, b in zip(trajs, back, strict=True):
        for field in ("obs", "acts", "rews"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
            assert getattr(a, field).dtype == getattr(b, field).dtype
        assert a.terminal == b.terminal


def test_an_existing_dataset_is_never_overwritten() -> None:
    demos.to_minari(demos.load("Hopper-v4", 1), "Hopper-v4", "hopper-once-v0")
    with pytest.raises(FileExistsError, match="never overwritten"):
        demos.to_minari(demos.load("Hopper-v4", 2), "Hopper-v4", "hopper-once-v0")
    assert len(demos.from_minari("hopper-once-v0")) == 1


def test_rmbil_trains_from_a_minari_dataset() -> None:
    demos.to_minari(demos.load("Hopper-v4", 2), "Hopper-v4", "hopper-train-v0")
    epochs = dict(dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1)
    model = RMBIL(demos.from_minari("hopper-train-v0"), preset="tiny", **epochs).learn(progress_bar=False)
    assert model.policy.predict(np.zeros(11, np.float32), deterministic=True)[0].shape == (3,)
