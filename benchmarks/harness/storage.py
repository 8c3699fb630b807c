"""Run folders and their files: write-once cells and fits, settings that a resumed run must match, summaries."""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from benchmarks.harness.config import HarnessConfig, RunSettingsError
from sb3_rmbil.save_util import write_atomically


def write_once(path: Path, data: str | bytes) -> None:
    """Writes ``path`` atomically, refusing to replace an existing file.

    Raises:
        FileExistsError: If ``path`` exists.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        raise FileExistsError(f"{path} exists; finished results are never overwritten.")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    (tmp.write_bytes if isinstance(data, bytes) else tmp.write_text)(data)
    try:
        os.link(tmp, path)  # atomic, and fails if path appeared meanwhile
    except FileExistsError:
        raise FileExistsError(f"{path} exists; finished results are never overwritten.") from None
    except OSError:  # a filesystem without hard links
        with open(path, "xb") as f:
            f.write(tmp.read_bytes())
    finally:
        tmp.unlink(missing_ok=True)


def write_json_once(path: Path, obj: Any) -> None:
    """:func:`write_once` of ``obj`` as indented JSON."""
    write_once(path, json.dumps(obj, indent=1, default=_json_default) + "\n")


def write_cell(path: Path, obj: Any) -> bool:
    """:func:`write_json_once` of a result cell, for run folders shared by several processes.

    If the cell appeared while this process was computing it (another process on the same folder finished it
    first), the existing file is kept, since finished results are never overwritten, and a warning says so.

    Returns:
        Whether this process wrote the file.
    """
    try:
        write_json_once(path, obj)
    except FileExistsError:
        warnings.warn(f"{path} was written meanwhile by another process; keeping that one.", stacklevel=2)
        return False
    return True


def replace_file(path: Path, data: str | bytes) -> None:
    """Writes a summary file atomically, replacing the previous version (summaries are derived from the cells)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path, lambda tmp: (tmp.write_bytes if isinstance(data, bytes) else tmp.write_text)(data))


def read_json(path: Path) -> Any:
    """Parses a JSON file."""
    with open(path) as f:
        return json.load(f)


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "item"):
        return obj.item()
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"not JSON serializable: {type(obj)}")


def env_tag(env_id: str) -> str:
    """``env_id`` as a folder name (``sb3_rmbil/HopperUneven-v0`` -> ``sb3_rmbil_HopperUneven-v0``)."""
    return env_id.replace("/", "_")


def open_run(config: HarnessConfig, methods: Iterable[str]) -> None:
    """Creates the run folder, or checks that a resumed one has the same settings.

    Writes ``run.json`` and ``methods/<method>.json`` the first time each is needed, for each method and for the
    companion methods they start from (their fits are made in the same folder).

    Raises:
        RunSettingsError: If the folder was started with other global or per-method settings.
    """
    run = config.run_dir
    run.mkdir(parents=True, exist_ok=True)
    _check_or_write(run / "run.json", config.fingerprint(), "the run")
    methods = list(methods)
    for method in list(methods):
        companion = config.learner(method).companion()
        if companion is not None and companion not in methods:
            methods.append(companion)
    for method in methods:
        learner = config.learner(method)
        _check_or_write(run / "methods" / f"{method}.json", learner.fingerprint(), f"method {method!r}", learner.comparable)


def _check_or_write(
    path: Path, wanted: dict[str, Any], what: str, comparable: Callable[[dict[str, Any]], dict[str, Any]] | None = None
) -> None:
    """Writes ``wanted`` to ``path``, or checks that the record there (through ``comparable``) equals it.

    Several processes may open one run folder at once (disjoint cells of one run): the one that loses the race to
    write the record checks it like a resumed run would.
    """
    wanted = json.loads(json.dumps(wanted, default=_json_default))
    if not path.exists():
        try:
            write_json_once(path, wanted)
            return
        except FileExistsError:  # another process wrote it meanwhile (atomically): check it below
            pass
    stored = read_json(path)
    stored = stored if comparable is None else json.loads(json.dumps(comparable(stored), default=_json_default))
    if stored != wanted:
        diff = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
        raise RunSettingsError(
            f"{path.parent if what == 'the run' else path} was started with other settings for {what} "
            f"(differing: {diff}; stored {[stored.get(k) for k in diff]}, now {[wanted.get(k) for k in diff]}). "
            "Finished cells are never mixed with cells of other settings: pass a new --name."
        )
