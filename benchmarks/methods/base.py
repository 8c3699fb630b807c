"""The harness's method interface: a :class:`Learner` fits on demonstrations and exposes SB3 policies to evaluate."""

from __future__ import annotations

import abc
import contextlib
import copy
import json
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar

import torch as th
from imitation.data import types
from imitation.util import logger as imit_logger
from stable_baselines3.common.policies import BasePolicy

from benchmarks.methods.evaluation import n_transitions


def _jsonable(value: Any) -> Any:
    """``value`` with tuples as lists and numpy scalars as Python numbers (for JSON and settings comparison)."""
    return json.loads(json.dumps(value, default=lambda o: o.item() if hasattr(o, "item") else str(o)))


def drop_legacy(record: dict[str, Any], legacy: dict[str, Any]) -> dict[str, Any]:
    """``record`` without the settings at their ``legacy`` value (settings added later, at the value that means what
    records written before them hold)."""
    return {k: v for k, v in record.items() if legacy.get(k, object()) != v}


class Learner(abc.ABC):
    """One imitation method with the harness's fit/predict interface.

    Subclasses set :attr:`name`, :attr:`defaults` (every setting with its default: an unknown setting raises
    ``TypeError`` listing the valid ones) and implement :meth:`_fit`, :meth:`save` and :meth:`_load`.

    Args:
        **settings: Overrides of :attr:`defaults`.

    Raises:
        TypeError: For an unknown setting.
    """

    name: ClassVar[str] = ""
    #: Every setting of the method with its default.
    defaults: ClassVar[dict[str, Any]] = {}
    #: Whether the method queries the expert policy during training (DART).
    uses_expert: ClassVar[bool] = False
    #: Whether the method interacts with the environment during training (DART, GAIL).
    uses_env: ClassVar[bool] = False

    def __init__(self, **settings: Any) -> None:
        unknown = sorted(set(settings) - set(self.defaults))
        if unknown:
            raise TypeError(f"Unknown setting(s) {unknown} for method {self.name!r}; valid: {sorted(self.defaults)}")
        self.settings: dict[str, Any] = _jsonable({**copy.deepcopy(self.defaults), **settings})
        self._policy: BasePolicy | None = None
        self.info: dict[str, Any] = {}
        #: A folder that outlives an interrupted fit of this cell (the harness sets it), where a method may keep the
        #: parts it finished (RMBIL's ensemble members) so that the next try resumes from them; None: no such folder.
        self.work_dir: Path | None = None

    @property
    def policy(self) -> BasePolicy:
        """The trained policy (an SB3 ``BasePolicy``; ``predict(obs, deterministic=True)`` as SB3's)."""
        if self._policy is None:
            raise RuntimeError(f"{self.name}: call fit() or load() first.")
        return self._policy

    def fit(
        self,
        demos: Sequence[types.Trajectory],
        env_id: str,
        seed: int,
        *,
        log_dir: str | Path | None = None,
        progress_bar: bool = True,
    ) -> dict[str, Any]:
        """Trains the method on ``demos`` for ``env_id``.

        Args:
            demos: Expert trajectories (``imitation`` ``Trajectory`` objects).
            env_id: Gymnasium id of the environment (spaces, sample period, and for DART/GAIL the env to interact with).
            seed: Seed of everything random in the fit (torch initialisation, batch sampling, rollouts).
            log_dir: Folder for the ``imitation``/SB3 logger's CSV files; no log files when None.
            progress_bar: Show tqdm progress bars.

        Returns:
            Info dict with at least ``fit_seconds``, ``env_steps`` (environment transitions used in training),
            ``expert_queries`` (expert actions requested in training), ``n_demos``, ``n_transitions`` and
            ``settings``; plus what the method reports. ``fit_seconds`` includes the ``reused_seconds`` of a companion
            fit and the ``resumed_seconds`` of parts resumed from :attr:`work_dir` (``own_fit_seconds``: this call's).

        Raises:
            ValueError: For empty demonstrations.
        """
        demos = list(demos)
        if not demos:
            raise ValueError(f"{self.name}: no demonstrations.")
        with contextlib.ExitStack() as scratch:
            if log_dir is None:
                # No log files, but GAIL's and DART's accumulate_means need a folder: one that the fit removes.
                log_dir, formats = scratch.enter_context(tempfile.TemporaryDirectory(prefix="sb3_rmbil-fit-")), []
            else:
                Path(log_dir).mkdir(parents=True, exist_ok=True)
                formats = ["csv"]
            logger = imit_logger.configure(str(log_dir), formats)
            th.manual_seed(seed)
            start = time.perf_counter()
            try:
                extra = self._fit(demos, env_id, seed, logger=logger, progress_bar=progress_bar)
            finally:
                logger.close()
        info: dict[str, Any] = dict(
            method=self.name,
            env_id=env_id,
            seed=int(seed),
            n_demos=len(demos),
            n_transitions=n_transitions(demos),
            fit_seconds=time.perf_counter() - start,
            env_steps=0,
            expert_queries=0,
        )
        info.update(extra)
        carried = info.get("reused_seconds", 0.0) + info.get("resumed_seconds", 0.0)
        if carried:
            # Work taken from a companion fit (see companion()), or finished by an interrupted try of this fit and
            # resumed from work_dir, is part of what this fit cost.
            info["own_fit_seconds"] = info["fit_seconds"]
            info["fit_seconds"] += carried
        info["settings"] = self.settings
        self.info = _jsonable(info)
        return self.info

    @abc.abstractmethod
    def _fit(
        self,
        demos: list[types.Trajectory],
        env_id: str,
        seed: int,
        *,
        logger: imit_logger.HierarchicalLogger,
        progress_bar: bool,
    ) -> dict[str, Any]:
        """Trains and sets ``self._policy``; returns the method's entries of the info dict."""

    #: Settings added after run folders of this method existed, with the value that means what those folders hold:
    #: left out of the fingerprint at that value, so the folders still resume.
    legacy: ClassVar[dict[str, Any]] = {}

    def fingerprint(self) -> dict[str, Any]:
        """What a run folder records of this method and a resumed run must match: its settings (JSON-able), without
        those at their :attr:`legacy` value."""
        return self.comparable(self.settings)

    def comparable(self, record: dict[str, Any]) -> dict[str, Any]:
        """A stored fingerprint as :meth:`fingerprint` would write it today (the default: without the settings at
        their :attr:`legacy` value), so that a run folder written by older code is compared on what its settings
        mean, not on how they were written."""
        return drop_legacy(record, self.legacy)

    def companion(self) -> str | None:
        """Name of a method whose fit on the same cell (env, demonstrations, seed) this fit starts from.

        The harness fits (or loads) that companion first and hands it over with :meth:`use_companion` before
        :meth:`fit`. None (the default): the fit stands alone.
        """
        return None

    def use_companion(self, learner: Learner, info: dict[str, Any], directory: str | Path) -> None:
        """Receives the finished companion fit named by :meth:`companion` (its learner, info dict and folder)."""
        raise NotImplementedError(f"{self.name} has no companion fit.")

    def variants(self, purpose: str = "demos") -> Iterator[tuple[str, BasePolicy]]:
        """The policies to evaluate, by name: ``(variant_name, policy)`` pairs.

        Consume each pair before asking for the next one: a variant may reconfigure a shared policy (RMBIL's gain).

        Args:
            purpose: ``"demos"`` (the demonstrations sweep) or ``"robustness"`` (may add variants, e.g. GAIL budgets).
        """
        del purpose
        yield self.name, self.policy

    @abc.abstractmethod
    def save(self, directory: str | Path) -> None:
        """Writes what :meth:`load` needs into the existing folder ``directory``."""

    @classmethod
    def load(cls, directory: str | Path, env_id: str, settings: dict[str, Any]) -> Learner:
        """Restores a learner written by :meth:`save`.

        Args:
            directory: The folder given to :meth:`save`.
            env_id: The env it was trained for.
            settings: Its settings (as recorded in its info dict).
        """
        learner = cls(**settings)
        learner._load(Path(directory), env_id)
        return learner

    @abc.abstractmethod
    def _load(self, directory: Path, env_id: str) -> None:
        """Sets ``self._policy`` (and what :meth:`variants` needs) from ``directory``."""
