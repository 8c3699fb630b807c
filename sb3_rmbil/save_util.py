"""Safe save and load: JSON for the description, tensors for the weights, nothing pickled.

A model file is a zip archive holding ``rmbil.json`` (format marker, version, hyperparameters, spaces) and
``state.pth`` (a dict of state dicts). ``state.pth`` is read with ``torch.load(weights_only=True)``, so opening an
untrusted file cannot run code.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from sb3_rmbil.version import __version__

FORMAT_VERSION = 1
_JSON, _STATE = "rmbil.json", "state.pth"


def write_atomically(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Calls ``write`` on a temporary name beside ``path`` and renames the file into place.

    A reader never sees a half-written file, and an interrupted or failed write leaves nothing: the temporary file
    (named for this process, so parallel writers never share one) is removed before the error propagates.

    Args:
        path: Destination file; replaced if it exists (callers that must not overwrite check before).
        write: Writes the whole file to the path it is given.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def box_to_json(space: spaces.Box) -> dict[str, Any]:
    """A JSON-able description of a 1-D ``Box``."""
    return {"low": space.low.tolist(), "high": space.high.tolist(), "dtype": str(space.dtype)}


def box_from_json(data: dict[str, Any]) -> spaces.Box:
    """Inverse of :func:`box_to_json`."""
    return spaces.Box(np.asarray(data["low"], dtype=data["dtype"]), np.asarray(data["high"], dtype=data["dtype"]))


def save_archive(path: str | os.PathLike, kind: str, meta: dict[str, Any], state: dict[str, Any], overwrite: bool) -> Path:
    """Writes a model archive.

    Args:
        path: Destination file; ``.zip`` is appended when it has no suffix.
        kind: Format marker checked by :func:`load_archive` (e.g. ``"sb3_rmbil.RMBIL"``).
        meta: JSON-serializable description.
        state: Nested dict of tensors (state dicts).
        overwrite: Replace an existing file. Without it, an existing file is never touched.

    Returns:
        The path written.

    Raises:
        FileExistsError: If the file exists and ``overwrite`` is False.
    """
    path = Path(path)
    if not path.suffix:
        path = path.with_suffix(".zip")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass overwrite=True to replace it, or choose another path.")
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    header = {"format": kind, "format_version": FORMAT_VERSION, "sb3_rmbil_version": __version__, **meta}

    def write(tmp: Path) -> None:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr(_JSON, json.dumps(header, indent=2))
            archive.writestr(_STATE, buffer.getvalue())

    return write_atomically(path, write)


def load_archive(
    path: str | os.PathLike, kind: str, device: torch.device | str = "cpu"
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Reads a model archive written by :func:`save_archive`.

    Args:
        path: The file.
        kind: Expected format marker.
        device: Where the tensors go.

    Returns:
        ``(meta, state)``.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If the file is not an archive of this kind, or of a newer format version.
    """
    path = Path(path)
    if not path.exists() and not path.suffix and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.exists():
        raise FileNotFoundError(f"No model file at {path}.")
    not_ours = f"{path} is not a {kind} model file (expected a zip archive with {_JSON} and {_STATE}, as written by save())."
    if not zipfile.is_zipfile(path):
        raise ValueError(not_ours)
    with zipfile.ZipFile(path) as archive:
        if not {_JSON, _STATE} <= set(archive.namelist()):
            raise ValueError(not_ours)
        try:
            meta = json.loads(archive.read(_JSON))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(not_ours) from err
        if not isinstance(meta, dict) or meta.get("format") != kind:
            found = meta.get("format") if isinstance(meta, dict) else None
            raise ValueError(f"{not_ours} Its format marker is {found!r}.")
        if meta.get("format_version", 0) > FORMAT_VERSION:
            raise ValueError(f"{path} uses format version {meta['format_version']}; upgrade sb3_rmbil to read it.")
        try:
            state = torch.load(io.BytesIO(archive.read(_STATE)), map_location=device, weights_only=True)
        except Exception as err:  # noqa: BLE001 - any unpickling failure means the file is not a plain tensor archive
            raise ValueError(f"{path}: {_STATE} does not hold plain tensors and was refused ({err}).") from err
    return meta, state
