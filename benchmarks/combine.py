"""One summary from the cells of several runs (``python -m benchmarks.combine``).

A setting tuned per task, or a baseline run once for many variants, lives in its own run folder. This reads the demos
cells of the named ``(run, env, method)`` sources, labels each source's variants (``rmbil`` -> ``rmbil[reachable]``),
and writes the usual summaries (``returns.csv``, ``table.md``, ``plot.png``, and for goal tasks ``success.png`` and
``paired.md``) under ``<out>/demos``. With ``--experiment robustness`` it reads the sources' robustness cells on the
env and each of its terrains instead, normalizes all of them with the expert and random policy measured by one run
(``--references``, the first source's by default), and writes ``<out>/robustness``. The cells are read, never moved or
changed; ``<out>`` must not hold that summary yet.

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
from benchmarks.experiments.robustness import robust_cells_dir, terrains_for, write_robustness_summaries
from benchmarks.harness.storage import read_json

#: What ``--experiment`` can combine.
EXPERIMENTS = ("demos", "robustness")


class Source(NamedTuple):
    """The cells (demos or robustness) of one method on one env in one run, shown under ``label``."""

    run: Path
    env_id: str
    method: str
    label: str


def _relabel(variant: str, method: str, label: str) -> str:
    """``rmbil`` -> ``label``; a variant's bracket is kept (``rmbil[K=1]`` -> ``rmbil[reachable][K=1]``)."""
    return label + variant[len(method) :] if variant.startswith(method) else f"{label}:{variant}"


def _robustness_folders(run: Path, env_id: str, method: str) -> list[Path]:
    return [robust_cells_dir(run, t, method) for t in terrains_for(env_id)]


def combined_cells(sources: Sequence[Source], experiment: str = "demos") -> list[dict[str, Any]]:
    """Every cell of ``experiment`` of each source, its method and variants relabelled.

    Raises:
        FileNotFoundError: A source has no cells (a wrong run folder, env id or method).
        ValueError: Two sources give the same label the same cell (env, terrain, label, demonstrations, seed).
    """
    cells, seen = [], {}
    for src in sources:
        if experiment == "demos":
            folders, pattern = [demos_cells_dir(src.run, src.env_id, src.method)], "n*_s*.json"
        else:
            folders, pattern = _robustness_folders(src.run, src.env_id, src.method), "s*.json"
        paths = sorted(p for folder in folders for p in folder.glob(pattern))
        if not paths:
            raise FileNotFoundError(f"No {experiment} cells in {folders[0]}: check the run folder, the env id and the method.")
        for path in paths:
            cell = read_json(path)
            key = (cell["env_id"], cell.get("terrain"), src.label, cell["n_demos"], cell["seed"])
            if key in seen:
                raise ValueError(f"{path} and {seen[key]} are the same cell {key}; give the sources different labels.")
            seen[key] = path
            cell["variants"] = {_relabel(v, src.method, src.label): res for v, res in cell["variants"].items()}
            cell["method"] = src.label
            cells.append(cell)
    return cells


def reference_cells(run: Path, env_ids: Sequence[str]) -> list[dict[str, Any]]:
    """The expert's and the random policy's robustness cells that ``run`` measured on each env and its terrains.

    Raises:
        FileNotFoundError: ``run`` lacks one of them.
    """
    cells = []
    for env_id in dict.fromkeys(env_ids):
        for which in ("_expert", "_random"):
            for folder in _robustness_folders(run, env_id, which):
                if not (folder / "ref.json").exists():
                    raise FileNotFoundError(f"No reference cell {folder / 'ref.json'}: pass --references a run with one.")
                cells.append(read_json(folder / "ref.json"))
    return cells


def combine(
    sources: Sequence[Source], out: Path, experiment: str = "demos", references: Path | None = None
) -> dict[str, Path]:
    """Writes the summaries of the sources' cells under ``out/<experiment>`` and returns their paths.

    Args:
        sources: The cells to show, each under its label.
        out: The folder that gets ``<experiment>/``.
        experiment: ``"demos"`` or ``"robustness"``.
        references: For ``"robustness"``: the run whose expert and random cells normalize every source's (the first
            source's run when None), so that every label is read against the same references.

    Raises:
        FileExistsError: ``out/<experiment>`` already holds a summary (it is never overwritten).
        ValueError: For an unknown experiment.
    """
    if experiment not in EXPERIMENTS:
        raise ValueError(f"Unknown experiment {experiment!r}; valid: {EXPERIMENTS}.")
    root = Path(out) / experiment
    if root.exists() and any(root.iterdir()):
        raise FileExistsError(f"{root} is not empty; remove it or pass another --out.")
    cells = combined_cells(sources, experiment)
    if experiment == "demos":
        return write_demos_summaries(cells, root)
    refs = reference_cells(references or sources[0].run, [src.env_id for src in sources])
    return write_robustness_summaries(refs + cells, root)


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="folder whose demos/ (or robustness/) gets the summaries")
    parser.add_argument("--experiment", choices=EXPERIMENTS, default="demos", help="which cells to combine")
    parser.add_argument(
        "--references", type=Path, help="robustness: the run whose expert and random cells normalize every source's"
    )
    parser.add_argument(
        "--source",
        nargs=4,
        action="append",
        required=True,
        metavar=("RUN", "ENV", "METHOD", "LABEL"),
        help="the cells of METHOD on ENV in the run folder RUN, shown as LABEL (repeat it)",
    )
    args = parser.parse_args(argv)
    try:
        sources = [Source(Path(r), e, m, label) for r, e, m, label in args.source]
        paths = combine(sources, args.out, args.experiment, args.references)
    except (FileNotFoundError, FileExistsError, ValueError) as err:
        raise SystemExit(str(err)) from None
    for path in paths.values():
        print(path)


if __name__ == "__main__":
    main()
