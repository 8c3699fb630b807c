"""The three experiments of the harness, their resumable per-cell storage, and their CSV / Markdown / PNG outputs.

* ``demos`` (paper Fig. 3): normalized return against the number of demonstrations, per method and env.
* ``robustness`` (paper Fig. 4): the 50-demonstration policies on the flat env and the ``sb3_rmbil/*`` terrains, with
  termination ignored (``sb3_rmbil.envs.IgnoreTermination``: every episode runs 1000 steps and a fallen robot keeps
  the +1 healthy bonus, as the paper's v2 envs did).
* ``dynamics`` (appendix D): RMBIL's Neural ODE against a one-step MLP, open loop on held-out demonstrations.

Layout of a run folder (``benchmarks/results/<run name>/``)::

    run.json                         global settings (write-once; a resume must match them)
    methods/<method>.json            each method's settings (write-once; a resume must match them)
    fits/<env>/<method>/n<N>_s<seed>/  one fit: fit.json (info, wall-clock, steps, queries, predict latency),
                                     the saved policy, log/ (imitation/SB3 CSV logs)
    demos/cells/<env>/<method>/n<N>_s<seed>.json           per-episode returns of every variant
    robustness/cells/<terrain>/<method>/s<seed>.json       same, on one terrain (plus _expert / _random references)
    dynamics/cells/<env>/n<N>_s<seed>.json (+ .npz)        open-loop errors (and predicted trajectories)
    <experiment>/returns.csv | errors.csv, table.md, plot.png   summaries of every cell present

A cell is finished when its file exists. Cell and fit files are written once (atomically, and never replaced): a
resumed run only adds missing cells. The summaries are rebuilt from all cell files at the end of every invocation.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import tqdm
from imitation.data import types
from imitation.policies.base import RandomPolicy
from torch import nn

from benchmarks import methods as M
from benchmarks import plotting
from sb3_rmbil import RMBIL, demos, experts
from sb3_rmbil.envs import TERRAIN_ENV_IDS
from sb3_rmbil.networks import mlp

EXPERIMENTS: tuple[str, ...] = ("demos", "robustness", "dynamics")
"""Valid experiment names."""

HARNESS_VERSION = 1

#: Seed bases of the evaluation streams (``base + 1000 * training seed``), far from the demonstrations' reset seeds
#: (< 1000) and the shipped reference returns' (10000, 20000).
DEMOS_EVAL_SEED = 1_000_000
ROBUST_EVAL_SEED = 2_000_000

#: Open-loop horizon of the dynamics experiment (appendix D: 200 steps for Hopper/Walker2d, 50 for HalfCheetah).
DYNAMICS_STEPS: dict[str, int] = {"Hopper": 200, "Walker2d": 200, "HalfCheetah": 50}
DEFAULT_DYNAMICS_STEPS = 200


class RunSettingsError(RuntimeError):
    """A resumed run was asked to use settings other than those it was started with."""


class UsageError(ValueError):
    """An experiment, env or number of demonstrations the harness cannot run (raised before any work starts)."""


# ---------------------------------------------------------------------------------------------------------- config
@dataclass
class HarnessConfig:
    """Everything an experiment needs besides the list of cells.

    Attributes:
        run_dir: The run folder.
        method_settings: Per method, the overrides of its learner's defaults.
        eval_episodes: Evaluation episodes per cell of the demos sweep (per training seed).
        robust_episodes: Evaluation episodes per terrain and policy.
        robust_steps: Episode length on the terrains (termination ignored).
        robust_demos: Demonstrations of the robustness policies.
        demo_kind: ``"stochastic"`` or ``"deterministic"`` shipped demonstrations.
        max_demo_steps: Truncate every demonstration to this many steps (quick tier); None keeps all 1000.
        dyn_heldout: Held-out demonstrations of the dynamics experiment (the last ones shipped).
        dyn_steps: Open-loop horizon override of the dynamics experiment (None: :data:`DYNAMICS_STEPS`).
        dyn_mlp_residual: The one-step MLP baseline predicts the increment (True) or the next state (False).
        eval_envs: Sub-envs stepped together in evaluation.
        progress: Show progress bars.
    """

    run_dir: Path
    method_settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    eval_episodes: int = 50
    robust_episodes: int = 50
    robust_steps: int = 1000
    robust_demos: int = 50
    demo_kind: str = "stochastic"
    max_demo_steps: int | None = None
    dyn_heldout: int = 10
    dyn_steps: int | None = None
    dyn_mlp_residual: bool = True
    eval_envs: int = 10
    progress: bool = True

    def fingerprint(self) -> dict[str, Any]:
        """The settings that shape cell results (stored in ``run.json``; a resume must match them)."""
        out = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("run_dir", "method_settings", "progress")}
        return dict(harness_version=HARNESS_VERSION, **out)

    def learner(self, method: str) -> M.Learner:
        """A fresh learner of ``method`` with this run's settings."""
        return M.make_learner(method, **self.method_settings.get(method, {}))


# ---------------------------------------------------------------------------------------------------------- storage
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
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    (tmp.write_bytes if isinstance(data, bytes) else tmp.write_text)(data)
    os.replace(tmp, path)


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
        _check_or_write(run / "methods" / f"{method}.json", config.learner(method).settings, f"method {method!r}")


def _check_or_write(path: Path, wanted: dict[str, Any], what: str) -> None:
    wanted = json.loads(json.dumps(wanted, default=_json_default))
    if path.exists():
        stored = read_json(path)
        if stored != wanted:
            diff = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
            raise RunSettingsError(
                f"{path.parent if what == 'the run' else path} was started with other settings for {what} "
                f"(differing: {diff}; stored {[stored.get(k) for k in diff]}, now {[wanted.get(k) for k in diff]}). "
                "Finished cells are never mixed with cells of other settings: pass a new --name."
            )
    else:
        write_json_once(path, wanted)


# ---------------------------------------------------------------------------------------------------------- demos
def truncate(traj: types.TrajectoryWithRew, steps: int | None) -> types.TrajectoryWithRew:
    """The first ``steps`` transitions of ``traj`` (all when None or longer)."""
    if steps is None or steps >= len(traj.acts):
        return traj
    return types.TrajectoryWithRew(
        obs=traj.obs[: steps + 1], acts=traj.acts[:steps], infos=None, terminal=False, rews=traj.rews[:steps]
    )


def demo_indices(n_demos: int, seed: int, pool: int) -> list[int]:
    """Which shipped demonstrations a cell trains on: the first ``n_demos`` of a seeded permutation of ``range(pool)``.

    The subsets are nested in ``n_demos`` for a given seed, and all ``pool`` demonstrations are used when
    ``n_demos == pool``.

    Raises:
        ValueError: If ``n_demos`` is not in ``[1, pool]``.
    """
    if not 1 <= n_demos <= pool:
        raise ValueError(f"n_demos must be in [1, {pool}], got {n_demos}")
    return sorted(int(i) for i in np.random.default_rng(seed).permutation(pool)[:n_demos])


def load_demos(
    env_id: str, indices: Sequence[int], kind: str = "stochastic", max_steps: int | None = None
) -> list[types.TrajectoryWithRew]:
    """The shipped demonstrations ``indices`` of ``env_id``, truncated to ``max_steps``."""
    trajs = demos.load(env_id, None, kind=kind)
    return [truncate(trajs[i], max_steps) for i in indices]


def n_shipped(env_id: str, kind: str = "stochastic") -> int:
    """Number of shipped demonstrations of ``env_id``."""
    return len(demos.load_arrays(env_id, kind)["seeds"])


def check_env(env_id: str, *, need_expert: bool = False) -> None:
    """Fails early with a clear message if ``env_id`` has no shipped demonstrations (or expert, when needed).

    Raises:
        UsageError: Naming the shipped envs.
    """
    if env_id not in demos.shipped_envs():
        raise UsageError(f"No shipped demonstrations for {env_id!r}; shipped: {demos.shipped_envs()}")
    if need_expert and env_id not in experts.shipped_envs():
        raise UsageError(
            f"No shipped expert for {env_id!r} (DART and the robustness references need one); "
            f"shipped: {experts.shipped_envs()}"
        )


# ---------------------------------------------------------------------------------------------------------- fits
def fit_dir(config: HarnessConfig, env_id: str, method: str, n_demos: int, seed: int) -> Path:
    """Folder of one fit."""
    return config.run_dir / "fits" / env_tag(env_id) / method / f"n{n_demos}_s{seed}"


def _load_fit(directory: Path, env_id: str, method: str) -> tuple[M.Learner, dict]:
    """A finished fit: its learner, restored with the settings in its ``fit.json``, and that info dict."""
    info = read_json(directory / "fit.json")
    return M.get_method(method).load(directory, env_id, info["settings"]), info


def ensure_fit(config: HarnessConfig, env_id: str, method: str, n_demos: int, seed: int) -> tuple[M.Learner, dict]:
    """Loads a finished fit, or fits, saves and commits it.

    The fit is written into a temporary folder and renamed into place once ``fit.json`` is in it, so an interrupted
    fit leaves no finished-looking folder.

    A learner with a companion method (:meth:`benchmarks.methods.Learner.companion`, e.g. MBIL reusing RMBIL's
    Neural ODE) gets that method's fit of the same cell first, loaded or fitted here.

    Returns:
        ``(learner, fit info)``.
    """
    final = fit_dir(config, env_id, method, n_demos, seed)
    if (final / "fit.json").exists():
        return _load_fit(final, env_id, method)
    learner = config.learner(method)
    companion = learner.companion()
    if companion is not None:
        if companion == method:
            raise ValueError(f"{method}: a method cannot be its own companion.")
        donor, donor_info = ensure_fit(config, env_id, companion, n_demos, seed)
        # Recorded relative to the run folder, so the record stays true when the folder moves.
        learner.use_companion(donor, donor_info, fit_dir(config, env_id, companion, n_demos, seed).relative_to(config.run_dir))
    indices = demo_indices(n_demos, seed, n_shipped(env_id, config.demo_kind))
    trajs = load_demos(env_id, indices, config.demo_kind, config.max_demo_steps)
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        info = learner.fit(trajs, env_id, seed, log_dir=tmp / "log", progress_bar=config.progress)
        learner.save(tmp)
        info["demo_indices"] = indices
        info["demo_kind"] = config.demo_kind
        info["max_demo_steps"] = config.max_demo_steps
        info["predict_us"] = M.predict_latency_us(learner.policy, trajs[0].obs[0])
        info["torch_threads"] = th.get_num_threads()
        write_json_once(tmp / "fit.json", info)
        if (final / "fit.json").exists():
            # Another process on the same run folder finished this fit first: keep its fit, which cells may use.
            shutil.rmtree(tmp, ignore_errors=True)
            warnings.warn(f"{final} was fitted meanwhile by another process; using that fit.", stacklevel=2)
            return _load_fit(final, env_id, method)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return learner, info


def fit_summary(info: dict[str, Any]) -> dict[str, Any]:
    """The cost figures of a fit that go into every result table."""
    keys = ("fit_seconds", "env_steps", "expert_queries", "checkpoint_eval_env_steps", "predict_us", "n_transitions")
    return {k: info[k] for k in keys if k in info}


def evaluate_variants(
    learner: M.Learner,
    purpose: str,
    env_id: str,
    episodes: int,
    seed: int,
    config: HarnessConfig,
    *,
    ignore_termination: bool = False,
    max_episode_steps: int | None = None,
) -> dict[str, dict[str, list]]:
    """Per-episode returns and lengths of each of ``learner``'s variants (same initial states for all)."""
    out = {}
    for name, policy in learner.variants(purpose):
        returns, lengths = M.evaluate_returns(
            policy,
            env_id,
            episodes,
            seed,
            ignore_termination=ignore_termination,
            max_episode_steps=max_episode_steps,
            n_envs=config.eval_envs,
        )
        out[name] = dict(returns=returns, lengths=lengths)
    return out


# ---------------------------------------------------------------------------------------------------------- demos sweep
def demos_cell_path(config: HarnessConfig, env_id: str, method: str, n_demos: int, seed: int) -> Path:
    """File of one cell of the demonstrations sweep."""
    return config.run_dir / "demos" / "cells" / env_tag(env_id) / method / f"n{n_demos}_s{seed}.json"


def run_demos(
    config: HarnessConfig, envs: Sequence[str], methods: Sequence[str], n_demos_list: Sequence[int], seeds: Sequence[int]
) -> dict[str, Path]:
    """The demonstrations sweep (Fig. 3): fits and evaluates every missing cell, then rebuilds the summaries.

    Returns:
        Paths of the summary files.
    """
    cells = [(e, m, n, s) for e in envs for n in n_demos_list for m in methods for s in seeds]
    bar = tqdm.tqdm(cells, desc="demos sweep", unit="cell", disable=not config.progress)
    for env_id, method, n, seed in bar:
        path = demos_cell_path(config, env_id, method, n, seed)
        if path.exists():
            continue
        bar.set_postfix_str(f"{env_id} {method} n={n} seed={seed}")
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
    return summarize_demos(config)


def _cells(root: Path) -> list[dict[str, Any]]:
    return [read_json(p) for p in sorted(root.glob("cells/**/*.json"))] if root.exists() else []


def summarize_demos(config: HarnessConfig) -> dict[str, Path]:
    """Writes ``demos/returns.csv``, ``demos/table.md`` and ``demos/plot.png`` from every demos cell of the run."""
    root = config.run_dir / "demos"
    cells = _cells(root)
    if not cells:
        return {}
    records = []
    for c in cells:
        for variant, res in c["variants"].items():
            normalized = demos.normalize_return(c["env_id"], res["returns"], "honoured")
            for i, (ret, length, norm) in enumerate(
                zip(res["returns"], res["lengths"], np.atleast_1d(normalized), strict=True)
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
                    )
                )
    paths = dict(csv=root / "returns.csv", table=root / "table.md", plot=root / "plot.png")
    replace_file(paths["csv"], to_csv(records))
    rows = aggregate(cells, records, group=("env_id", "variant", "n_demos"))
    replace_file(paths["table"], demos_markdown(rows))
    plotting.plot_demos(rows, paths["plot"])
    return paths


def aggregate(cells: list[dict], records: list[dict], group: tuple[str, ...]) -> list[dict[str, Any]]:
    """One row per ``group`` value: normalized and raw return statistics, plus the mean fit costs over seeds."""
    by: dict[tuple, list[dict]] = {}
    for r in records:
        by.setdefault(tuple(r[g] for g in group), []).append(r)
    fits: dict[tuple, list[dict]] = {}
    for c in cells:
        for variant in c["variants"]:
            key = tuple({**c, "variant": variant}.get(g) for g in group)
            fits.setdefault(key, []).append(c.get("fit", {}))
    rows = []
    for key, recs in sorted(by.items(), key=lambda kv: tuple(str(k) for k in kv[0])):
        norm = np.array([r["normalized"] for r in recs])
        raw = np.array([r["return"] for r in recs])
        seed_means = [np.mean([r["normalized"] for r in recs if r["seed"] == s]) for s in sorted({r["seed"] for r in recs})]
        row: dict[str, Any] = dict(zip(group, key, strict=True))
        row.update(
            method=recs[0]["method"],
            norm_mean=float(norm.mean()),
            norm_std=float(norm.std()),
            norm_min=float(norm.min()),
            norm_max=float(norm.max()),
            seed_std=float(np.std(seed_means)),
            raw_mean=float(raw.mean()),
            raw_std=float(raw.std()),
            n_seeds=len(seed_means),
            n_episodes=len(recs),
        )
        if "normalized_measured" in recs[0]:
            row["norm_measured_mean"] = float(np.mean([r["normalized_measured"] for r in recs]))
        costs = fits.get(key, [])
        for k in ("fit_seconds", "env_steps", "expert_queries", "checkpoint_eval_env_steps"):
            values = [f[k] for f in costs if k in f]
            row[k] = float(np.mean(values)) if values else (0.0 if k != "fit_seconds" else float("nan"))
        lat = [f["predict_us"] for f in costs if "predict_us" in f]
        row["predict_us"] = float(np.median(lat)) if lat else float("nan")
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------------------------- robustness
def terrains_for(env_id: str) -> list[str]:
    """The flat env itself, then the ``sb3_rmbil/*`` terrains built on it (none for HalfCheetah)."""
    base = env_id.split("-")[0]
    return [env_id] + [t for t, kw in TERRAIN_ENV_IDS.items() if kw["base_env"] == base]


def robust_cell_path(config: HarnessConfig, terrain: str, method: str, seed: int | None) -> Path:
    """File of one robustness cell (``seed=None``: a reference policy, ``method`` ``_expert`` / ``_random``)."""
    name = "ref.json" if seed is None else f"s{seed}.json"
    return config.run_dir / "robustness" / "cells" / env_tag(terrain) / method / name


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
    jobs: list[tuple[str, str, str, int | None]] = []
    for env_id in envs:
        terrains = terrains_for(env_id)
        if len(terrains) == 1:
            tqdm.tqdm.write(f"robustness: no sb3_rmbil terrains are built on {env_id}; evaluating the flat env only.")
        for terrain in terrains:
            jobs += [(env_id, terrain, ref, None) for ref in ("_expert", "_random")]
            jobs += [(env_id, terrain, m, s) for m in methods for s in seeds]
    bar = tqdm.tqdm(jobs, desc="robustness", unit="cell", disable=not config.progress)
    for env_id, terrain, method, seed in bar:
        path = robust_cell_path(config, terrain, method, seed)
        if path.exists():
            continue
        bar.set_postfix_str(f"{terrain} {method} seed={seed}")
        eval_seed = ROBUST_EVAL_SEED + 1000 * (seed or 0)
        start = time.perf_counter()
        kwargs = dict(ignore_termination=True, max_episode_steps=config.robust_steps)
        if seed is None:
            policy = _reference_policy(env_id, method, eval_seed)
            returns, lengths = M.evaluate_returns(
                policy, terrain, config.robust_episodes, eval_seed, n_envs=config.eval_envs, **kwargs
            )
            variants, fit = {method.lstrip("_"): dict(returns=returns, lengths=lengths)}, {}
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
    return summarize_robustness(config)


def _reference_policy(env_id: str, which: str, seed: int) -> Any:
    if which == "_expert":
        return experts.load(env_id)
    obs_space, act_space, _ = M.env_spaces(env_id)
    act_space.seed(seed)
    return RandomPolicy(obs_space, act_space)


def summarize_robustness(config: HarnessConfig) -> dict[str, Path]:
    """Writes ``robustness/returns.csv``, ``table.md`` and ``plot.png`` from every robustness cell of the run.

    Two normalizations: ``normalized`` uses the shipped ``"ignored"`` reference of the flat env
    (``sb3_rmbil.demos.normalize_return``), ``normalized_measured`` the expert and random policies measured by this
    run on the flat env under the same protocol as the learners (IgnoreTermination, +1 bonus kept).
    """
    root = config.run_dir / "robustness"
    cells = _cells(root)
    if not cells:
        return {}
    measured: dict[str, dict[str, float]] = {}
    for c in cells:
        if c["seed"] is None and c["terrain"] == c["env_id"]:
            name = c["method"].lstrip("_")
            measured.setdefault(c["env_id"], {})[name] = float(np.mean(c["variants"][name]["returns"]))
    records = []
    for c in cells:
        ref = measured.get(c["env_id"], {})
        for variant, res in c["variants"].items():
            normalized = np.atleast_1d(demos.normalize_return(c["env_id"], res["returns"], "ignored"))
            for i, (ret, length, norm) in enumerate(zip(res["returns"], res["lengths"], normalized, strict=True)):
                nm = (ret - ref["random"]) / (ref["expert"] - ref["random"]) if {"expert", "random"} <= set(ref) else math.nan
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
                        **{"return": ret, "length": length, "normalized": float(norm), "normalized_measured": nm},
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


# ---------------------------------------------------------------------------------------------------------- dynamics
class OneStepMLP(nn.Module):
    """The appendix-D baseline: a discrete one-step model ``x_(i+1) = x_i + f_omega(x_i, u_i)`` on normalized data.

    Args:
        state_dim: State size.
        action_dim: Input size.
        hidden: Hidden widths (the Neural ODE's, e.g. 2 x 256).
        activation: Hidden activation (the Neural ODE's).
        residual: Predict the increment (``x + f``, default) or the next state itself (``f``, the paper's literal
            ``x_(i+1) = f_omega(x_i, u_i)``).
    """

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int], activation: str, residual: bool = True) -> None:
        super().__init__()
        self.residual = residual
        self.net = mlp(state_dim + action_dim, state_dim, hidden, activation, last_layer_gain=0.1 if residual else 1.0)

    def forward(self, x: th.Tensor, u: th.Tensor) -> th.Tensor:
        """Next normalized state."""
        out = self.net(th.cat([x, u], dim=-1))
        return x + out if self.residual else out

    def rollout(self, x0: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """Open-loop prediction, ``(batch, horizon + 1, state_dim)`` with ``x_hat[0] = x0``."""
        states = [x0]
        for i in range(actions.shape[1]):
            states.append(self(states[-1], actions[:, i]))
        return th.stack(states, dim=1)


def train_one_step_mlp(
    model: OneStepMLP,
    rmbil: RMBIL,
    trajs: Sequence[types.Trajectory],
    seed: int,
    progress_bar: bool = True,
) -> dict[str, Any]:
    """Fits ``model`` on the one-step loss ``L(tau = 1)`` with the Neural ODE's data, normalization and schedule.

    Same normalized transitions (RMBIL's normalizers), batch size, learning rate and decay, epochs, tolerance and
    gradient clipping as RMBIL's dynamics phase.

    Returns:
        ``{"epochs", "loss", "seconds", "batches"}``.
    """
    cfg = rmbil.config
    gen = th.Generator().manual_seed(seed)
    with th.no_grad():
        xs, us, ys = [], [], []
        for t in trajs:
            obs = rmbil.obs_normalizer(th.as_tensor(np.asarray(t.obs, np.float32)))
            xs.append(obs[:-1])
            ys.append(obs[1:])
            us.append(rmbil.act_normalizer(th.as_tensor(np.asarray(t.acts, np.float32))))
        x, u, y = th.cat(xs), th.cat(us), th.cat(ys)
    opt = th.optim.Adam(model.parameters(), lr=cfg.dynamics_lr)
    sched = th.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_decay_every, gamma=cfg.lr_decay)
    start, loss_value, batches, epochs = time.perf_counter(), float("nan"), 0, 0
    for _ in tqdm.trange(cfg.dynamics_epochs, desc="one-step MLP", leave=False, disable=not progress_bar):
        total = 0.0
        for idx in th.randperm(len(x), generator=gen).split(cfg.batch_size):
            loss = th.mean((model(x[idx], u[idx]) - y[idx]) ** 2)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.max_grad_norm is not None:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            opt.step()
            total += loss.item() * len(idx)
            batches += 1
        loss_value = total / len(x)
        epochs += 1
        sched.step()
        if loss_value < cfg.dynamics_tol:
            break
    return dict(epochs=epochs, loss=loss_value, seconds=time.perf_counter() - start, batches=batches)


def dynamics_cell_path(config: HarnessConfig, env_id: str, n_demos: int, seed: int) -> Path:
    """File of one dynamics cell (its predicted trajectories are in the ``.npz`` beside it)."""
    return config.run_dir / "dynamics" / "cells" / env_tag(env_id) / f"n{n_demos}_s{seed}.json"


def dynamics_horizon(env_id: str, config: HarnessConfig) -> int:
    """Open-loop steps of the dynamics experiment for ``env_id``."""
    if config.dyn_steps is not None:
        return config.dyn_steps
    return DYNAMICS_STEPS.get(env_id.split("-")[0], DEFAULT_DYNAMICS_STEPS)


def run_dynamics(
    config: HarnessConfig, envs: Sequence[str], n_demos_list: Sequence[int], seeds: Sequence[int]
) -> dict[str, Path]:
    """The dynamics-accuracy experiment (appendix D).

    For each cell: RMBIL (this run's ``rmbil`` settings) runs its dynamics phase only (``train_dynamics``) on
    ``n_demos`` demonstrations drawn from all but the last ``dyn_heldout`` shipped ones; a :class:`OneStepMLP` of the
    same hidden size is fitted on ``L(tau=1)`` with the same data; both predict open loop from the initial state of
    each held-out demonstration under its recorded actions. ``L_eval(s) = 1/n sum_{i<=s} ||x_hat_i - x_e_i||^2`` in
    normalized state units (RMBIL's normalizer), ``n`` = the horizon.

    Returns:
        Paths of the summary files.
    """
    rmbil_settings = config.learner("rmbil").settings
    cells = [(e, n, s) for e in envs for n in n_demos_list for s in seeds]
    bar = tqdm.tqdm(cells, desc="dynamics", unit="cell", disable=not config.progress)
    for env_id, n, seed in bar:
        path = dynamics_cell_path(config, env_id, n, seed)
        if path.exists():
            continue
        bar.set_postfix_str(f"{env_id} n={n} seed={seed}")
        total = n_shipped(env_id, config.demo_kind)
        pool = total - config.dyn_heldout
        if pool < 1:
            raise ValueError(f"dynamics: {total} shipped demonstrations cannot hold out {config.dyn_heldout}.")
        train_idx = demo_indices(n, seed, pool)
        held_idx = list(range(pool, total))
        train = load_demos(env_id, train_idx, config.demo_kind, config.max_demo_steps)
        held = demos.load(env_id, None, kind=config.demo_kind)
        held = [held[i] for i in held_idx]
        result, arrays = _dynamics_cell(env_id, train, held, seed, rmbil_settings, config)
        result.update(env_id=env_id, n_demos=n, seed=seed, train_indices=train_idx, heldout_indices=held_idx)
        npz = path.with_suffix(".npz")
        if npz.exists():  # left by an interrupted cell: the JSON, written last, is what marks a cell finished
            npz.unlink()
        write_once(npz, _npz_bytes(arrays))
        write_cell(path, result)
    return summarize_dynamics(config)


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _dynamics_cell(
    env_id: str,
    train: list[types.TrajectoryWithRew],
    held: list[types.TrajectoryWithRew],
    seed: int,
    rmbil_settings: dict[str, Any],
    config: HarnessConfig,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    obs_space, act_space, dt = M.env_spaces(env_id)
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in rmbil_settings["overrides"].items()}
    th.manual_seed(seed)
    model = RMBIL(
        train,
        observation_space=obs_space,
        action_space=act_space,
        rng=np.random.default_rng(seed),
        device="cpu",
        preset=rmbil_settings["preset"],
        sample_period=dt,
        **overrides,
    )
    node_fit = model.train_dynamics(progress_bar=config.progress)
    cfg = model.config
    th.manual_seed(seed + 1)
    baseline = OneStepMLP(obs_space.shape[0], act_space.shape[0], cfg.dynamics_hidden, cfg.activation, config.dyn_mlp_residual)
    mlp_fit = train_one_step_mlp(baseline, model, train, seed, config.progress)
    steps = min(dynamics_horizon(env_id, config), min(len(t.acts) for t in held))
    with th.no_grad():
        x = th.stack([model.obs_normalizer(th.as_tensor(np.asarray(t.obs[: steps + 1], np.float32))) for t in held])
        u = th.stack([model.act_normalizer(th.as_tensor(np.asarray(t.acts[:steps], np.float32))) for t in held])
        pred = {
            "node": model.dynamics.rollout(x[:, 0], u, model.sample_period),
            "mlp": baseline.rollout(x[:, 0], u),
        }
        errors = {k: ((p - x) ** 2).sum(dim=-1).numpy() for k, p in pred.items()}  # (held, steps + 1)
        raw = {k: model.obs_normalizer.inverse(p).numpy() for k, p in pred.items()}
    result = dict(
        experiment="dynamics",
        steps=steps,
        sample_period=dt,
        units="normalized state (RMBIL's obs normalizer)",
        mlp_residual=config.dyn_mlp_residual,
        rmbil_config=cfg.to_dict(),
        node_fit=dataclasses.asdict(node_fit),
        mlp_fit=mlp_fit,
        sq_error={k: v.tolist() for k, v in errors.items()},
        l_eval={k: (np.cumsum(v, axis=1) / steps).tolist() for k, v in errors.items()},
    )
    arrays = dict(
        true=np.stack([np.asarray(t.obs[: steps + 1], np.float32) for t in held]),
        node=raw["node"],
        mlp=raw["mlp"],
    )
    return result, arrays


def summarize_dynamics(config: HarnessConfig) -> dict[str, Path]:
    """Writes ``dynamics/errors.csv``, ``table.md``, ``plot.png`` (``L_eval`` curves) and ``dims_<env>.png``."""
    root = config.run_dir / "dynamics"
    paths_in = sorted(root.glob("cells/**/*.json")) if root.exists() else []
    if not paths_in:
        return {}
    cells = [read_json(p) for p in paths_in]
    records = []
    for c in cells:
        for model_name, curves in c["l_eval"].items():
            for h, (curve, sq) in enumerate(zip(curves, c["sq_error"][model_name], strict=True)):
                for s, (le, e) in enumerate(zip(curve, sq, strict=True)):
                    records.append(
                        dict(
                            experiment="dynamics",
                            env_id=c["env_id"],
                            n_demos=c["n_demos"],
                            seed=c["seed"],
                            model=model_name,
                            heldout_demo=c["heldout_indices"][h],
                            step=s,
                            sq_error=e,
                            l_eval=le,
                        )
                    )
    paths = dict(csv=root / "errors.csv", table=root / "table.md", plot=root / "plot.png")
    replace_file(paths["csv"], to_csv(records))
    replace_file(paths["table"], dynamics_markdown(cells))
    plotting.plot_dynamics(cells, paths["plot"])
    for env_id in sorted({c["env_id"] for c in cells}):
        first = next(p for p, c in zip(paths_in, cells, strict=True) if c["env_id"] == env_id)
        with np.load(first.with_suffix(".npz")) as arrays:
            out = root / f"dims_{env_tag(env_id)}.png"
            plotting.plot_dimensions(
                {k: arrays[k][0] for k in arrays.files}, read_json(first), out, dt=read_json(first)["sample_period"]
            )
            paths[f"dims_{env_tag(env_id)}"] = out
    return paths


# ---------------------------------------------------------------------------------------------------------- output
def to_csv(records: list[dict[str, Any]]) -> str:
    """Records as CSV text (pandas), columns in first-seen order."""
    import pandas as pd

    return pd.DataFrame.from_records(records).to_csv(index=False)


def markdown_table(rows: list[dict[str, Any]], columns: list[tuple[str, str]]) -> str:
    """A GitHub Markdown table of ``rows`` with ``(header, key or format function)`` columns."""
    lines = ["| " + " | ".join(h for h, _ in columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for row in rows:
        cells = [fmt(row) if callable(fmt) else str(row.get(fmt, "")) for _, fmt in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _n(value: float, digits: int = 0) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:,.{digits}f}"


_COST_COLUMNS: list[tuple[str, Any]] = [
    ("fit wall-clock (s)", lambda r: _n(r["fit_seconds"], 0)),
    ("env steps (train)", lambda r: _n(r["env_steps"])),
    ("env steps (ckpt eval)", lambda r: _n(r["checkpoint_eval_env_steps"])),
    ("expert queries", lambda r: _n(r["expert_queries"])),
    ("predict (us)", lambda r: _n(r["predict_us"], 0)),
]


def demos_markdown(rows: list[dict[str, Any]]) -> str:
    """The demos-sweep table."""
    head = (
        "# Demonstrations sweep (paper Fig. 3)\n\n"
        "Normalized return `(R - R_random) / (R_expert - R_random)` with the shipped references (termination honoured), "
        "deterministic policies. `mean +/- std` pools every evaluation episode of every training seed; `seed std` is the "
        "std of the per-seed means (`-` with one seed). `gail` is the best of its checkpoints (selected on separate "
        "evaluation episodes of the training env, whose steps are the `ckpt eval` column). RMBIL variants are one fit "
        "evaluated at several `K_n`. Costs are means over seeds; `predict` is the median latency of one `predict` on one "
        "observation.\n\n"
    )
    columns: list[tuple[str, Any]] = [
        ("env", "env_id"),
        ("method", "variant"),
        ("demos", "n_demos"),
        ("normalized mean +/- std", lambda r: f"{r['norm_mean']:.3f} +/- {r['norm_std']:.3f}"),
        ("seed std", lambda r: f"{r['seed_std']:.3f}" if r["n_seeds"] > 1 else "-"),
        ("return", lambda r: f"{r['raw_mean']:.0f} +/- {r['raw_std']:.0f}"),
        ("seeds x episodes", lambda r: f"{r['n_seeds']} x {r['n_episodes'] // max(r['n_seeds'], 1)}"),
        *_COST_COLUMNS,
    ]
    rows = sorted(rows, key=lambda r: (r["env_id"], r["n_demos"], plotting.variant_sort_key(r["variant"])))
    return head + markdown_table(rows, columns)


def robustness_markdown(rows: list[dict[str, Any]], measured: dict[str, dict[str, float]]) -> str:
    """The robustness table."""
    refs = "; ".join(
        f"{env}: expert {v.get('expert', math.nan):.0f}, random {v.get('random', math.nan):.0f}" for env, v in measured.items()
    )
    head = (
        "# Robustness (paper Fig. 4)\n\n"
        "Every episode runs its full length with termination ignored (`sb3_rmbil.envs.IgnoreTermination`: a fallen "
        "robot keeps the +1 healthy bonus, as the paper's v2 envs did). `normalized` uses the shipped `ignored` "
        "reference of the flat env (`sb3_rmbil.demos.normalize_return(..., 'ignored')`, measured with "
        "`terminate_when_unhealthy=False`, i.e. *without* the bonus once fallen); `norm. (measured ref)` uses the expert "
        f"and random policies measured here on the flat env under the learners' protocol ({refs}). "
        "`gail` is the best checkpoint, `gail[<budget>]` the checkpoint at that many training steps. "
        "Costs are those of the fits (means over seeds).\n\n"
    )
    columns: list[tuple[str, Any]] = [
        ("env", "env_id"),
        ("terrain", "terrain"),
        ("method", "variant"),
        ("normalized mean", lambda r: f"{r['norm_mean']:.3f}"),
        ("std", lambda r: f"{r['norm_std']:.3f}"),
        ("min", lambda r: f"{r['norm_min']:.3f}"),
        ("max", lambda r: f"{r['norm_max']:.3f}"),
        ("norm. (measured ref)", lambda r: f"{r.get('norm_measured_mean', math.nan):.3f}"),
        ("return", lambda r: f"{r['raw_mean']:.0f} +/- {r['raw_std']:.0f}"),
        ("seeds x episodes", lambda r: f"{r['n_seeds']} x {r['n_episodes'] // max(r['n_seeds'], 1)}"),
        *_COST_COLUMNS,
    ]
    rows = sorted(
        rows, key=lambda r: (r["env_id"], r["terrain"] != r["env_id"], r["terrain"], plotting.variant_sort_key(r["variant"]))
    )
    return head + markdown_table(rows, columns)


def dynamics_markdown(cells: list[dict[str, Any]]) -> str:
    """The dynamics table: ``L_eval`` at a few horizons, mean +/- std over held-out demonstrations and seeds."""
    head = (
        "# Dynamics accuracy (appendix D)\n\n"
        "Open-loop prediction from the initial state of each held-out demonstration under its recorded actions. "
        "`L_eval(s) = 1/n sum_{i<=s} ||x_hat_i - x_e_i||^2` in normalized state units, `n` the horizon. "
        "`node`: RMBIL's Neural ODE after `train_dynamics`; `mlp`: one-step MLP of the same hidden size fitted on "
        "`L(tau=1)` with the same data and schedule.\n\n"
    )
    rows = []
    by: dict[tuple, list[dict]] = {}
    for c in cells:
        by.setdefault((c["env_id"], c["n_demos"]), []).append(c)
    for (env_id, n), group in sorted(by.items()):
        steps = group[0]["steps"]
        marks = sorted({s for s in (10, 50, 100, steps) if s <= steps})
        for model_name in ("node", "mlp"):
            curves = np.concatenate([np.asarray(c["l_eval"][model_name]) for c in group])
            row = dict(env_id=env_id, n_demos=n, model=model_name, n=len(curves))
            for s in marks:
                row[f"L({s})"] = f"{np.mean(curves[:, s]):.4g} +/- {np.std(curves[:, s]):.2g}"
            row["fit (s)"] = _n(
                float(np.mean([c["node_fit"]["seconds"] if model_name == "node" else c["mlp_fit"]["seconds"] for c in group])),
                1,
            )
            rows.append(row)
    keys = [k for k in rows[0] if k.startswith("L(")] if rows else []
    columns: list[tuple[str, Any]] = [
        ("env", "env_id"),
        ("train demos", "n_demos"),
        ("model", "model"),
        ("held-out x seeds", "n"),
        *[(f"L_eval{k[1:]}", k) for k in keys],
        ("fit (s)", "fit (s)"),
    ]
    return head + markdown_table(rows, columns)


def run_experiments(
    config: HarnessConfig,
    experiments: Sequence[str],
    envs: Sequence[str],
    methods: Sequence[str],
    n_demos_list: Sequence[int],
    seeds: Sequence[int],
    dyn_demos: Sequence[int],
) -> dict[str, dict[str, Path]]:
    """Runs the requested experiments in order (demos, robustness, dynamics) and returns their summary paths.

    Raises:
        UsageError: For an unknown experiment, an env without shipped demonstrations (or expert where needed), or a
            number of demonstrations above what is shipped.
        RunSettingsError: If a resumed run folder has other settings.
    """
    unknown = sorted(set(experiments) - set(EXPERIMENTS))
    if unknown:
        raise UsageError(f"Unknown experiment(s) {unknown}; valid: {list(EXPERIMENTS)}")
    need_expert = "robustness" in experiments or "dart" in methods
    for env_id in envs:
        check_env(env_id, need_expert=need_expert)
        shipped = n_shipped(env_id, config.demo_kind)
        wanted = (list(n_demos_list) if "demos" in experiments else []) + (
            [config.robust_demos] if "robustness" in experiments else []
        )
        if any(not 1 <= n <= shipped for n in wanted):
            raise UsageError(f"{env_id}: numbers of demonstrations must be in [1, {shipped}], got {sorted(set(wanted))}")
        if "dynamics" in experiments and any(not 1 <= n <= shipped - config.dyn_heldout for n in dyn_demos):
            raise UsageError(
                f"{env_id}: the dynamics experiment trains on at most {shipped - config.dyn_heldout} demonstrations "
                f"({config.dyn_heldout} of {shipped} are held out), got {list(dyn_demos)}"
            )
    # Only the methods the requested experiments use: the dynamics experiment alone needs RMBIL's settings only.
    used = list(methods) if {"demos", "robustness"} & set(experiments) else []
    open_run(config, used + (["rmbil"] if "dynamics" in experiments and "rmbil" not in used else []))
    out: dict[str, dict[str, Path]] = {}
    if "demos" in experiments:
        out["demos"] = run_demos(config, envs, methods, n_demos_list, seeds)
    if "robustness" in experiments:
        out["robustness"] = run_robustness(config, envs, methods, seeds)
    if "dynamics" in experiments:
        out["dynamics"] = run_dynamics(config, envs, dyn_demos, seeds)
    return out
