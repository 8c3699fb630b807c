"""The demonstrations sweep (paper Fig. 3): normalized return against the number of demonstrations."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.harness.cells import ensure_fit, evaluate_variants, fit_summary
from benchmarks.harness.config import HarnessConfig
from benchmarks.harness.executors import Job, run_waves
from benchmarks.harness.storage import env_tag, read_json, replace_file, write_cell
from benchmarks.reporting import plotting
from benchmarks.reporting.tables import (
    aggregate,
    demos_markdown,
    paired_success_markdown,
    paired_success_rows,
    to_csv,
)
from benchmarks.seeds import DEMOS_EVAL_SEED
from sb3_rmbil import demos


def demos_cells_dir(run_dir: Path, env_id: str, method: str) -> Path:
    """Folder of one method's cells on one env in a run's demonstrations sweep (``n<demos>_s<seed>.json`` files)."""
    return Path(run_dir) / "demos" / "cells" / env_tag(env_id) / method


def demos_cell_path(config: HarnessConfig, env_id: str, method: str, n_demos: int, seed: int) -> Path:
    """File of one cell of the demonstrations sweep."""
    return demos_cells_dir(config.run_dir, env_id, method) / f"n{n_demos}_s{seed}.json"


def demos_cell(config: HarnessConfig, env_id: str, method: str, n: int, seed: int) -> None:
    """Fits (or loads) one cell's learner, evaluates every variant and writes the cell (a no-op if it exists)."""
    path = demos_cell_path(config, env_id, method, n, seed)
    if path.exists():
        return
    learner, info = ensure_fit(config, env_id, method, n, seed)
    start = time.perf_counter()
    eval_seed = DEMOS_EVAL_SEED + 1000 * seed
    variants = evaluate_variants(learner, "demos", env_id, config.eval_episodes, eval_seed, config)
    write_cell(
        path,
        dict(
            experiment="demos",
            env_id=env_id,
            method=method,
            n_demos=n,
            seed=seed,
            eval_seed=eval_seed,
            termination="honoured",
            eval_seconds=time.perf_counter() - start,
            fit=fit_summary(info),
            variants=variants,
        ),
    )


def run_demos(
    config: HarnessConfig, envs: Sequence[str], methods: Sequence[str], n_demos_list: Sequence[int], seeds: Sequence[int]
) -> dict[str, Path]:
    """The demonstrations sweep (Fig. 3): fits and evaluates every missing cell, then rebuilds the summaries.

    Cells of methods that start from a companion fit (MBIL from RMBIL) run in a second wave, after the companions.

    Returns:
        Paths of the summary files.
    """
    cells = [(e, m, n, s) for e in envs for n in n_demos_list for m in methods for s in seeds]
    missing = [c for c in cells if not demos_cell_path(config, *c).exists()]
    waves: list[list[Job]] = [[], []]
    for cell in missing:
        waves[config.learner(cell[1]).companion() is not None].append((demos_cell, (config, *cell)))
    run_waves(config, waves, "demos sweep")
    return summarize_demos(config)


def _cells(root: Path) -> list[dict[str, Any]]:
    return [read_json(p) for p in sorted(root.glob("cells/**/*.json"))] if root.exists() else []


def summarize_demos(config: HarnessConfig) -> dict[str, Path]:
    """Writes ``demos/returns.csv``, ``demos/table.md`` and ``demos/plot.png`` from every demos cell of the run, and
    on goal-conditioned tasks ``demos/success.png`` (success rate against demonstrations) and ``demos/paired.md``
    (each method's successes against BC's on the same episodes) when the run has BC cells."""
    root = config.run_dir / "demos"
    cells = _cells(root)
    if not cells:
        return {}
    return write_demos_summaries(cells, root, _gail_infos(config))


def write_demos_summaries(
    cells: Sequence[dict[str, Any]], root: Path, gail_infos: Sequence[dict[str, Any]] = ()
) -> dict[str, Path]:
    """The summaries of :func:`summarize_demos` from the given cells, written under ``root`` (replaced if present:
    they are derived from the cells), plus ``gail_curve.png`` when GAIL fit infos are given.

    Returns:
        Paths of the summary files.
    """
    records = []
    for c in cells:
        for variant, res in c["variants"].items():
            normalized = demos.normalize_return(c["env_id"], res["returns"], "honoured")
            successes = res.get("successes", [None] * len(res["returns"]))  # goal-conditioned tasks only
            for i, (ret, length, norm, success) in enumerate(
                zip(res["returns"], res["lengths"], np.atleast_1d(normalized), successes, strict=True)
            ):
                records.append(
                    dict(
                        experiment="demos",
                        env_id=c["env_id"],
                        method=c["method"],
                        variant=variant,
                        n_demos=c["n_demos"],
                        seed=c["seed"],
                        episode=i,
                        eval_seed=c["eval_seed"],
                        **{"return": ret, "length": length, "normalized": float(norm)},
                        **({} if success is None else {"success": bool(success)}),
                    )
                )
    paths = dict(csv=root / "returns.csv", table=root / "table.md", plot=root / "plot.png")
    replace_file(paths["csv"], to_csv(records))
    rows = aggregate(list(cells), records, group=("env_id", "variant", "n_demos"))
    replace_file(paths["table"], demos_markdown(rows))
    plotting.plot_demos(rows, paths["plot"])
    if any("success_mean" in r for r in rows):
        paths["success_plot"] = root / "success.png"
        plotting.plot_demos([r for r in rows if "success_mean" in r], paths["success_plot"], metric="success")
        paired = paired_success_rows(records)
        if paired:
            paths["paired"] = root / "paired.md"
            replace_file(paths["paired"], paired_success_markdown(paired))
    if gail_infos:
        paths["gail_curve"] = root / "gail_curve.png"
        plotting.plot_gail_curves(gail_infos, demos.normalize_return, paths["gail_curve"])
    return paths


def _gail_infos(config: HarnessConfig) -> list[dict[str, Any]]:
    """GAIL fit infos of the run: its finished fits, or the copies committed under ``fit_info/`` (fits are not)."""
    found = {}
    for pattern in ("fit_info/*/gail/*.json", "fits/*/gail/*/fit.json"):
        for path in sorted(config.run_dir.glob(pattern)):
            info = read_json(path)
            found[(info["env_id"], info["n_demos"], info["seed"])] = info
    return list(found.values())
