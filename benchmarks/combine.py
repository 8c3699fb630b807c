"""One demonstrations-sweep summary from the cells of several runs (``python -m benchmarks.combine``).

A setting tuned per task, or a baseline run once for many variants, lives in its own run folder. This reads the demos
cells of the named ``(run, env, method)`` sources, labels each source's variants (``rmbil`` -> ``rmbil[reachable]``),
and writes the usual summaries (``returns.csv``, ``table.md``, ``plot.png``, and for goal tasks ``success.png`` and
``paired.md``) under ``<out>/demos``. The cells are read, never moved or changed; ``<out>`` must not hold a summary yet.

Example: the goal tasks with each task's chosen RMBIL generator beside the baselines::

    python -m benchmarks.combine --out benchmarks/results/goal_sweep \\
        --source benchmarks/results/goal_harness_reachable PointMaze_UMaze-v3 rmbil 'rmbil[reachable]' \\
        --source benchmarks/results/goal_harness PointMaze_UMaze-v3 bc bc
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

from benchmarks.experiments.demos import demos_cells_dir, write_demos_summaries
from benchmarks.harness.storage import read_json


class Source(NamedTuple):
    """The demos cells of one method on one env in one run, shown under ``label``."""

    run: Path
    env_id: str
    method: str
    label: str


def _relabel(variant: str, method: str, label: str) -> str:
    """``rmbil`` -> ``label``; a variant's bracket is kept (``rmbil[K=1]`` -> ``rmbil[reachable][K=1]``)."""
    return label + variant[len(method) :] if variant.startswith(method) else f"{label}:{variant}"


def combined_cells(sources: Sequence[Source]) -> list[dict[str, Any]]:
    """Every demos cell of each source, its method and variants relabelled.

    Raises:
        FileNotFoundError: A source has no cells (a wrong run folder, env id or method).
        ValueError: Two sources give the same label the same cell (env, label, demonstrations, seed).
    """
    cells, seen = [], {}
    for src in sources:
        folder = demos_cells_dir(src.run, src.env_id, src.method)
        paths = sorted(folder.glob("n*_s*.json"))
        if not paths:
            raise FileNotFoundError(f"No demos cells in {folder}: check the run folder, the env id and the method.")
        for path in paths:
            cell = read_json(path)
            key = (cell["env_id"], src.label, cell["n_demos"], cell["seed"])
            if key in seen:
                raise ValueError(f"{path} and {seen[key]} are the same cell {key}; give the sources different labels.")
            seen[key] = path
            cell["variants"] = {_relabel(v, src.method, src.label): res for v, res in cell["variants"].items()}
            cell["method"] = src.label
            cells.append(cell)
    return cells


def combine(sources: Sequence[Source], out: Path) -> dict[str, Path]:
    """Writes the summaries of the sources' cells under ``out/demos`` and returns their paths.

    Raises:
        FileExistsError: ``out/demos`` already holds a summary (it is never overwritten).
    """
    root = Path(out) / "demos"
    if root.exists() and any(root.iterdir()):
        raise FileExistsError(f"{root} is not empty; remove it or pass another --out.")
    return write_demos_summaries(combined_cells(sources), root)


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="folder whose demos/ gets the summaries")
    parser.add_argument(
        "--source",
        nargs=4,
        action="append",
        required=True,
        metavar=("RUN", "ENV", "METHOD", "LABEL"),
        help="the demos cells of METHOD on ENV in the run folder RUN, shown as LABEL (repeat it)",
    )
    args = parser.parse_args(argv)
    try:
        paths = combine([Source(Path(r), e, m, label) for r, e, m, label in args.source], args.out)
    except (FileNotFoundError, FileExistsError, ValueError) as err:
        raise SystemExit(str(err)) from None
    for path in paths.values():
        print(path)


if __name__ == "__main__":
    main()
