"""The path of one benchmark cell: which demonstrations it trains on, its fit (made once, then loaded), its evaluation."""

from __future__ import annotations

import os
import platform
import shutil
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from imitation.data import types

from benchmarks import methods as M
from benchmarks.harness.config import HarnessConfig, UsageError
from benchmarks.harness.storage import env_tag, read_json, write_json_once
from sb3_rmbil import demos, experts


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else ``platform.processor()``).

    Recorded in every ``fit.json`` with the torch version and thread count: one machine re-fits BC bit for bit with the
    same thread count (checked), while a re-fit made in another session differed from its original
    (``benchmarks/results/hopper_bc_terrains``), as kernels that differ by CPU would make it.
    """
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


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


def fits_root(run_dir: Path, env_id: str, method: str) -> Path:
    """Folder of one method's fits on one env in a run (one ``n<demos>_s<seed>`` folder per fit)."""
    return Path(run_dir) / "fits" / env_tag(env_id) / method


def fit_dir(config: HarnessConfig, env_id: str, method: str, n_demos: int, seed: int) -> Path:
    """Folder of one fit."""
    return fits_root(config.run_dir, env_id, method) / f"n{n_demos}_s{seed}"


def _load_fit(directory: Path, env_id: str, method: str) -> tuple[M.Learner, dict]:
    """A finished fit: its learner, restored with the settings in its ``fit.json``, and that info dict."""
    info = read_json(directory / "fit.json")
    return M.get_method(method).load(directory, env_id, info["settings"]), info


def ensure_fit(config: HarnessConfig, env_id: str, method: str, n_demos: int, seed: int) -> tuple[M.Learner, dict]:
    """Loads a finished fit, or fits, saves and commits it.

    The fit is written into a temporary folder and renamed into place once ``fit.json`` is in it, so an interrupted
    fit leaves no finished-looking folder. Its ``.<cell>.work`` folder (``Learner.work_dir``) survives an interruption
    and is removed once the fit is in place: a learner keeps finished parts there (RMBIL's ensemble members).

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
    learner.work_dir = final.with_name(f".{final.name}.work")  # kept if the fit is interrupted, removed once done
    try:
        info = learner.fit(trajs, env_id, seed, log_dir=tmp / "log", progress_bar=config.progress)
        learner.save(tmp)
        info["demo_indices"] = indices
        info["demo_kind"] = config.demo_kind
        info["max_demo_steps"] = config.max_demo_steps
        info["predict_us"] = M.predict_latency_us(learner.policy, trajs[0].obs[0])
        info["torch_threads"] = th.get_num_threads()
        info["cpu"], info["torch_version"] = cpu_model(), th.__version__  # float results depend on both
        write_json_once(tmp / "fit.json", info)
        if (final / "fit.json").exists():
            # Another process on the same run folder finished this fit first: keep its fit, which cells may use.
            shutil.rmtree(tmp, ignore_errors=True)
            warnings.warn(f"{final} was fitted meanwhile by another process; using that fit.", stacklevel=2)
            return _load_fit(final, env_id, method)
        os.rename(tmp, final)
        shutil.rmtree(learner.work_dir, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return learner, info


def fit_job(config: HarnessConfig, env_id: str, method: str, n_demos: int, seed: int) -> None:
    """:func:`ensure_fit` as a job of an executor: the fit lands in the run folder, nothing is returned."""
    ensure_fit(config, env_id, method, n_demos, seed)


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
    """Per-episode returns and lengths (and on a goal-conditioned task successes) of each of ``learner``'s variants
    (same initial states for all)."""
    out = {}
    for name, policy in learner.variants(purpose):
        out[name] = M.evaluate_episodes(
            policy,
            env_id,
            episodes,
            seed,
            ignore_termination=ignore_termination,
            max_episode_steps=max_episode_steps,
            n_envs=config.eval_envs,
        )
    return out
