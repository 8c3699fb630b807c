"""The robustness experiment (paper Fig. 4): the 50-demonstration policies on the flat env and the terrains, with
termination ignored.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import tqdm

from benchmarks import methods as M
from benchmarks.experiments.demos import _cells
from benchmarks.harness.cells import ensure_fit, evaluate_variants, fit_job, fit_summary
from benchmarks.harness.config import HarnessConfig
from benchmarks.harness.executors import Job, run_waves
from benchmarks.harness.storage import env_tag, read_json, replace_file, write_cell
from benchmarks.reporting import plotting
from benchmarks.reporting.tables import aggregate, robustness_markdown, to_csv
from benchmarks.seeds import ROBUST_EVAL_SEED
from sb3_rmbil import demos, experts
from sb3_rmbil.envs import TERRAIN_ENV_IDS


def terrains_for(env_id: str) -> list[str]:
    """The flat env itself, then the ``sb3_rmbil/*`` terrains built on it (none for HalfCheetah)."""
    base = env_id.split("-")[0]
    return [env_id] + [t for t, kw in TERRAIN_ENV_IDS.items() if kw["base_env"] == base]


def robust_cell_path(config: HarnessConfig, terrain: str, method: str, seed: int | None) -> Path:
    """File of one robustness cell (``seed=None``: a reference policy, ``method`` ``_expert`` / ``_random``)."""
    return _cell_path(config.run_dir, terrain, method, seed)


def robust_cells_dir(run_dir: Path, terrain: str, method: str) -> Path:
    """Folder of one method's robustness cells on one terrain in the run ``run_dir`` (``s<seed>.json``, or
    ``ref.json`` for ``_expert`` / ``_random``)."""
    return run_dir / "robustness" / "cells" / env_tag(terrain) / method


def _cell_path(run_dir: Path, terrain: str, method: str, seed: int | None) -> Path:
    return robust_cells_dir(run_dir, terrain, method) / ("ref.json" if seed is None else f"s{seed}.json")


def terrain_references(run_dir: Path, terrain: str, steps: int) -> dict[str, float]:
    """Mean returns of the expert and the random policy that run ``run_dir``'s robustness experiment measured on
    ``terrain`` in episodes of ``steps`` steps: ``{"expert": ..., "random": ...}``, or ``{}`` where either cell is
    missing or was made with episodes of another length."""
    refs = {}
    for which in ("expert", "random"):
        path = _cell_path(run_dir, terrain, f"_{which}", None)
        if not path.exists():
            return {}
        cell = read_json(path)
        if cell["episode_steps"] != steps:
            return {}
        refs[which] = float(np.mean(cell["variants"][which]["returns"]))
    return refs


def robustness_cell(config: HarnessConfig, env_id: str, terrain: str, method: str, seed: int | None) -> None:
    """Evaluates one policy (a fitted learner's variants, or ``_expert`` / ``_random``) on one terrain."""
    path = robust_cell_path(config, terrain, method, seed)
    if path.exists():
        return
    eval_seed = ROBUST_EVAL_SEED + 1000 * (seed or 0)
    start = time.perf_counter()
    kwargs = dict(ignore_termination=True, max_episode_steps=config.robust_steps)
    if seed is None:
        policy = _reference_policy(env_id, method, eval_seed)
        episodes = M.evaluate_episodes(policy, terrain, config.robust_episodes, eval_seed, n_envs=config.eval_envs, **kwargs)
        variants, fit = {method.lstrip("_"): episodes}, {}
    else:
        learner, info = ensure_fit(config, env_id, method, config.robust_demos, seed)
        variants = evaluate_variants(learner, "robustness", terrain, config.robust_episodes, eval_seed, config, **kwargs)
        fit = fit_summary(info)
    write_cell(
        path,
        dict(
            experiment="robustness",
            env_id=env_id,
            terrain=terrain,
            method=method,
            n_demos=config.robust_demos if seed is not None else None,
            seed=seed,
            eval_seed=eval_seed,
            termination="ignored (sb3_rmbil.envs.IgnoreTermination: +1 healthy bonus kept)",
            episode_steps=config.robust_steps,
            eval_seconds=time.perf_counter() - start,
            fit=fit,
            variants=variants,
        ),
    )


def run_robustness(
    config: HarnessConfig, envs: Sequence[str], methods: Sequence[str], seeds: Sequence[int]
) -> dict[str, Path]:
    """The robustness experiment (Fig. 4).

    For each env: the policies fitted on ``robust_demos`` demonstrations (reusing the demos sweep's fits when present)
    and the expert and a uniform-random policy, each on the flat env and every terrain, ``robust_episodes`` episodes of
    ``robust_steps`` steps with termination ignored.

    Returns:
        Paths of the summary files.
    """
    cells: list[tuple[str, str, str, int | None]] = []
    for env_id in envs:
        terrains = terrains_for(env_id)
        if len(terrains) == 1:
            tqdm.tqdm.write(f"robustness: no sb3_rmbil terrains are built on {env_id}; evaluating the flat env only.")
        for terrain in terrains:
            cells += [(env_id, terrain, ref, None) for ref in ("_expert", "_random")]
            cells += [(env_id, terrain, m, s) for m in methods for s in seeds]
    missing = [c for c in cells if not robust_cell_path(config, c[1], c[2], c[3]).exists()]
    # Each fit once, before the terrains that evaluate it (companions first), then every cell.
    fits = sorted({(c[0], c[2], c[3]) for c in missing if c[3] is not None})
    waves: list[list[Job]] = [[], [], []]
    for env_id, method, seed in fits:
        job = (fit_job, (config, env_id, method, config.robust_demos, seed))
        waves[config.learner(method).companion() is not None].append(job)
    waves[2] = [(robustness_cell, (config, *c)) for c in missing]
    run_waves(config, waves, "robustness")
    return summarize_robustness(config)


def _reference_policy(env_id: str, which: str, seed: int) -> Any:
    return experts.load(env_id) if which == "_expert" else M.random_policy(env_id, seed)


def normalize(ret: float, ref: dict[str, float]) -> float:
    """``ret`` with ``ref``'s expert at 1 and random policy at 0 (nan without both)."""
    if not {"expert", "random"} <= set(ref):
        return math.nan
    return (ret - ref["random"]) / (ref["expert"] - ref["random"])


def summarize_robustness(config: HarnessConfig) -> dict[str, Path]:
    """Writes ``robustness/returns.csv``, ``table.md`` and ``plot.png`` from every robustness cell of the run.

    Three normalizations: ``normalized`` uses the shipped ``"ignored"`` reference of the flat env
    (``sb3_rmbil.demos.normalize_return``), ``normalized_measured`` the expert and random policies measured by this
    run on the flat env under the same protocol as the learners (IgnoreTermination, +1 bonus kept), and
    ``normalized_terrain`` those measured on the same terrain (expert 1 and random 0 on every panel; the plot uses it).
    """
    root = config.run_dir / "robustness"
    return write_robustness_summaries(_cells(root), root)


def write_robustness_summaries(cells: Sequence[dict[str, Any]], root: Path) -> dict[str, Path]:
    """The summaries of :func:`summarize_robustness` from the given cells (the learners' and the ``_expert`` /
    ``_random`` references, whose returns normalize every learner's), written under ``root`` (replaced if present:
    they are derived from the cells).

    Returns:
        Paths of the summary files (none without cells).
    """
    cells = list(cells)
    if not cells:
        return {}
    on_terrain: dict[str, dict[str, float]] = {}  # expert and random returns measured on each terrain
    for c in cells:
        if c["seed"] is None:
            name = c["method"].lstrip("_")
            on_terrain.setdefault(c["terrain"], {})[name] = float(np.mean(c["variants"][name]["returns"]))
    measured = {c["env_id"]: on_terrain[c["env_id"]] for c in cells if c["env_id"] in on_terrain}
    records = []
    for c in cells:
        ref, local = measured.get(c["env_id"], {}), on_terrain.get(c["terrain"], {})
        for variant, res in c["variants"].items():
            normalized = np.atleast_1d(demos.normalize_return(c["env_id"], res["returns"], "ignored"))
            n = len(res["returns"])  # cells made before falls and distances were recorded have nan there
            falls, distances = res.get("falls", [math.nan] * n), res.get("distances", [math.nan] * n)
            rows = zip(res["returns"], res["lengths"], normalized, falls, distances, strict=True)
            for i, (ret, length, norm, fell, distance) in enumerate(rows):
                nm, nt = normalize(ret, ref), normalize(ret, local)
                records.append(
                    dict(
                        experiment="robustness",
                        env_id=c["env_id"],
                        terrain=c["terrain"],
                        method=c["method"].lstrip("_"),
                        variant=variant,
                        n_demos=c["n_demos"],
                        seed=c["seed"] if c["seed"] is not None else "",
                        episode=i,
                        eval_seed=c["eval_seed"],
                        **{
                            "return": ret,
                            "length": length,
                            "normalized": float(norm),
                            "normalized_measured": nm,
                            "normalized_terrain": nt,
                            "fell": float(fell),
                            "distance": distance,
                        },
                    )
                )
    for c in cells:
        c["method"] = c["method"].lstrip("_")
    paths = dict(csv=root / "returns.csv", table=root / "table.md", plot=root / "plot.png")
    replace_file(paths["csv"], to_csv(records))
    rows = aggregate(cells, records, group=("env_id", "terrain", "variant"))
    replace_file(paths["table"], robustness_markdown(rows, measured))
    plotting.plot_robustness(rows, paths["plot"])
    return paths
