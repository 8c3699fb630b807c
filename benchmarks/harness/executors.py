"""How a run's cells are computed: in this process, or as Ray tasks on a local or an existing cluster.

An experiment hands :func:`run_waves` its missing cells as *waves*: lists of ``(function, arguments)`` jobs, where
every job of a wave may run at the same time and a wave starts when the one before it has finished (a fit before
the cells that evaluate it, RMBIL's fit before the MBIL fit that reuses its Neural ODE). Each job writes its own
write-once file (:mod:`benchmarks.harness.storage`), so the resume and never-overwrite rules, and every per-episode
return, are the same whichever executor ran it. Jobs return nothing: results travel through the run folder.

Ray is an extra (``pip install -e ".[distributed]"``). ``executor="ray"`` starts a local cluster with ``workers`` CPUs,
or joins ``ray_address``; every job is a task of one CPU that sets torch to ``threads`` threads, as the serial run does.
On a cluster of several machines, the run folder must be on storage that every node sees (see docs/benchmarks.md).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import tqdm

from benchmarks.harness.config import HarnessConfig
from sb3_rmbil.registry import Registry

#: One unit of work: a module-level function and its positional arguments (the first is the HarnessConfig).
Job = tuple[Callable[..., None], tuple[Any, ...]]


def _call(job: Job, threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    fn, args = job
    fn(*args)


def _serial(config: HarnessConfig, waves: Sequence[Sequence[Job]], desc: str) -> None:
    jobs = [job for wave in waves for job in wave]
    for fn, args in tqdm.tqdm(jobs, desc=desc, unit="job", disable=not config.progress):
        fn(*args)


def _ray(config: HarnessConfig, waves: Sequence[Sequence[Job]], desc: str) -> None:
    try:
        import ray
    except ImportError:
        raise ImportError('--executor ray needs the distributed extra: pip install -e ".[distributed]"') from None
    if not ray.is_initialized():
        # Ray starts its workers at niceness 15: beside any other job (here: a second experiment) they then get almost
        # no CPU (a one-second fit took 60 s). Local workers run at the driver's priority instead.
        os.environ.setdefault("RAY_worker_niceness", "0")
        if config.ray_address:
            ray.init(address=config.ray_address, log_to_driver=False)
        else:
            ray.init(num_cpus=config.workers, include_dashboard=False, log_to_driver=False)
    task = ray.remote(num_cpus=1, max_retries=0)(_call)
    bar = tqdm.tqdm(total=sum(len(w) for w in waves), desc=f"{desc} (ray)", unit="job", disable=not config.progress)
    for wave in waves:
        pending = [task.remote(job, config.threads) for job in wave]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            ray.get(done)  # re-raises a job's exception here
            bar.update(len(done))
    bar.close()


#: The executors by name.
EXECUTORS: Registry[Callable[[HarnessConfig, Sequence[Sequence[Job]], str], None]] = Registry(
    "executor", {"serial": _serial, "ray": _ray}
)


def run_waves(config: HarnessConfig, waves: Sequence[Sequence[Job]], desc: str) -> None:
    """Runs every job of every wave with ``config.executor``, wave after wave."""
    EXECUTORS.get(config.executor)(config, [list(w) for w in waves if w], desc)
