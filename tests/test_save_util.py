"""The archive writer: whole files or none, never a user's file replaced unasked, nothing left behind by a failure."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest
import torch

from sb3_rmbil.save_util import load_archive, save_archive, write_atomically

KIND = "sb3_rmbil.test"


def test_write_atomically_replaces_the_file_whole(tmp_path: Path):
    path = tmp_path / "fit.json"
    path.write_text("old")
    seen = []

    def write(tmp: Path) -> None:
        tmp.write_text("new")
        seen.append(path.read_text())  # while the new file is being written, the old one is still whole at path

    assert write_atomically(path, write) == path
    assert seen == ["old"] and path.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["fit.json"]


def test_a_failed_write_leaves_neither_the_file_nor_a_temporary(tmp_path: Path):
    def fail(tmp: Path) -> None:
        tmp.write_text("half")
        raise KeyboardInterrupt  # an interrupt too: BaseException, not only Exception

    with pytest.raises(KeyboardInterrupt):
        write_atomically(tmp_path / "fit.pt", fail)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_save_keeps_the_previous_file_and_leaves_no_temporary(tmp_path: Path, monkeypatch):
    path = save_archive(tmp_path / "model", KIND, {"a": 1}, {"w": torch.ones(2)}, overwrite=False)
    before = path.read_bytes()

    def full_disk(self, name, data, *args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(zipfile.ZipFile, "writestr", full_disk)
    with pytest.raises(OSError, match="No space"):
        save_archive(path, KIND, {"a": 2}, {"w": torch.zeros(2)}, overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["model.zip"]
    assert path.read_bytes() == before


def test_save_refuses_an_existing_file_unless_asked_and_round_trips(tmp_path: Path):
    path = save_archive(tmp_path / "model", KIND, {"a": 1}, {"w": torch.ones(2)}, overwrite=False)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_archive(path, KIND, {"a": 2}, {"w": torch.zeros(2)}, overwrite=False)
    save_archive(path, KIND, {"a": 2}, {"w": torch.zeros(2)}, overwrite=True)
    meta, state = load_archive(path, KIND)
    assert meta["a"] == 2 and torch.equal(state["w"], torch.zeros(2))
    assert [p.name for p in tmp_path.iterdir()] == ["model.zip"]
