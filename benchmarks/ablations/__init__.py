"""Research scripts beside the harness: the Hopper ablation of RMBIL's options and its robustness run.

They evaluate with the harness's :func:`benchmarks.methods.evaluate_returns` on the harness's seed streams
(:mod:`benchmarks.seeds`), so no ablation episode starts where a demonstration or a reference return did.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import methods as M
from benchmarks.experiments.demos import demos_cells_dir
from benchmarks.harness.cells import fits_root
from sb3_rmbil import demos


def harness_returns(run: Path, env_id: str, cell: str) -> dict[str, float]:
    """The normalized mean return of every variant of the ``rmbil`` cell ``cell`` (e.g. ``n5_s0``) of ``run``'s demos
    sweep.

    Raises:
        FileNotFoundError: If the run has no such cell.
    """
    path = demos_cells_dir(run, env_id, "rmbil") / f"{cell}.json"
    variants = json.loads(path.read_text())["variants"]
    return {k: float(np.mean(demos.normalize_return(env_id, np.asarray(v["returns"])))) for k, v in variants.items()}


def refuse_existing(stem: Path) -> None:
    """Exits with a message if ``stem.json`` or ``stem.md`` exists: an ablation never overwrites its outputs."""
    for suffix in (".json", ".md"):
        if stem.with_suffix(suffix).exists():
            raise SystemExit(f"{stem.with_suffix(suffix)} exists; remove it or pass another --out.")


def write_result(stem: Path, result: dict[str, Any], table: str) -> None:
    """Writes ``stem.json`` (the result) and ``stem.md`` (its table), creating the folder, and prints the table."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    stem.with_suffix(".json").write_text(json.dumps(result, indent=1))
    stem.with_suffix(".md").write_text(table)
    print(table)


def stored_fits(run: Path, env_id: str, n_demos: int, method: str = "rmbil") -> dict[int, Path]:
    """Training seed -> folder of the run's finished ``method`` fit with ``n_demos`` demonstrations.

    A folder counts once its ``fit.json`` is in place (the harness renames a fit into place only then); an ``rmbil``
    fit needs its ``rmbil.zip`` too.
    """
    root = fits_root(run, env_id, method)
    needed = ("fit.json", "rmbil.zip") if method == "rmbil" else ("fit.json",)
    found = {int(d.name.split("_s")[1]): d for d in root.glob(f"n{n_demos}_s*") if all((d / name).exists() for name in needed)}
    if not found:
        raise SystemExit(f"{root} holds no finished fit with {n_demos} demonstrations (n{n_demos}_s<seed>/fit.json).")
    return dict(sorted(found.items()))


def stored_learners(run: Path, env_id: str, n_demos: int, method: str = "rmbil") -> Iterator[tuple[int, M.Learner]]:
    """``(training seed, learner)`` for each of :func:`stored_fits`, loaded one at a time with the run's ``method``
    settings (``methods/<method>.json``)."""
    fits = stored_fits(run, env_id, n_demos, method)
    settings = json.loads((run / "methods" / f"{method}.json").read_text())
    settings.pop("config", None)
    for seed, folder in fits.items():
        yield seed, M.METHODS[method].load(folder, env_id, settings)
