"""The methods of the benchmark harness behind one interface: RMBIL, MBIL, BC, DART and GAIL.

Every method is a :class:`Learner`: ``fit(demos, env_id, seed)`` trains it and returns an info dict (wall-clock,
environment steps, expert queries and method-specific details), :attr:`Learner.policy` is an SB3
:class:`~stable_baselines3.common.policies.BasePolicy` with ``predict``, :meth:`Learner.variants` lists the policies to
evaluate (RMBIL at several ``K_n``, GAIL at several checkpoints), and :meth:`Learner.save` / :meth:`Learner.load` store
and restore what evaluation needs. :data:`METHODS` is the registry by name; :func:`make_learner` builds one.

Network size, as the paper's appendix C.2 asks of every baseline: the imitating policy has 4 hidden layers of 320 ELU
units (:data:`POLICY_HIDDEN`), with observations normalized.

Example:
    >>> from sb3_rmbil import demos
    >>> learner = make_learner("bc", n_batches=500)
    >>> info = learner.fit(demos.load("Hopper-v4", 5), "Hopper-v4", seed=0)
    >>> action, _ = learner.policy.predict(obs, deterministic=True)
"""

from __future__ import annotations

import abc
import contextlib
import copy
import dataclasses
import functools
import json
import math
import time
import types as pytypes
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar
from unittest import mock

import gymnasium as gym
import numpy as np
import torch as th
import tqdm
from gymnasium import spaces
from imitation.algorithms import bc
from imitation.algorithms.adversarial import common as adversarial_common
from imitation.algorithms.adversarial.gail import GAIL
from imitation.data import rollout, types
from imitation.data.wrappers import RolloutInfoWrapper
from imitation.policies.base import NormalizeFeaturesExtractor
from imitation.rewards.reward_nets import BasicRewardNet, NormalizedRewardNet
from imitation.util import logger as imit_logger
from imitation.util import networks
from imitation.util import util as imit_util
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from torch import nn

from benchmarks import dart
from sb3_rmbil import RMBIL, experts

#: Hidden layers of every imitating policy (BC, DART, GAIL's generator): appendix C.2, "4 hidden layers with 320 neurons
#: and ELU activation".
POLICY_HIDDEN: tuple[int, ...] = (320, 320, 320, 320)
POLICY_ACTIVATION: type[nn.Module] = nn.ELU

#: Seed offsets of the evaluation streams, far from the demonstrations' reset seeds (< 1000) and from the reference
#: returns' (10000, 20000), so no evaluation episode starts where a demonstration did.
GAIL_CHECKPOINT_EVAL_SEED = 3_000_000


# ---------------------------------------------------------------------------------------------------------- policies
class DemoNormalizeExtractor(FlattenExtractor):
    """Flattens observations and normalizes them with fixed statistics of the training data.

    The mean and standard deviation are buffers (saved in the state dict), set once with :meth:`set_statistics` before
    training and never updated afterwards, so training and evaluation see the same transformation.

    Args:
        observation_space: The observation space.
    """

    def __init__(self, observation_space: gym.Space) -> None:
        super().__init__(observation_space)
        self.register_buffer("obs_mean", th.zeros(self.features_dim))
        self.register_buffer("obs_std", th.ones(self.features_dim))

    @th.no_grad()
    def set_statistics(self, observations: np.ndarray, min_std: float = 1e-3) -> None:
        """Sets the normalization to the mean and standard deviation of ``observations`` (``(N, obs_dim)``)."""
        obs = th.as_tensor(np.array(observations, dtype=np.float32).reshape(len(observations), -1))
        self.obs_mean.copy_(obs.mean(dim=0))
        self.obs_std.copy_(obs.std(dim=0, unbiased=False).clamp_min(min_std))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """Normalized, flattened observations."""
        return (super().forward(observations) - self.obs_mean) / self.obs_std


def policy_kwargs(normalizer: str = "demo", value_hidden: Sequence[int] = ()) -> dict[str, Any]:
    """Keyword arguments of an SB3 ``ActorCriticPolicy`` with the paper's 4 x 320 ELU policy network.

    Args:
        normalizer: ``"demo"`` (fixed statistics of the training data, :class:`DemoNormalizeExtractor`) or
            ``"running"`` (imitation's ``NormalizeFeaturesExtractor`` with a ``RunningNorm``, as imitation's tuned
            GAIL configs use for the RL generator).
        value_hidden: Hidden layers of the value network (BC and DART do not use it: ``()``).

    Raises:
        ValueError: For an unknown normalizer.
    """
    if normalizer == "demo":
        extractor: dict[str, Any] = dict(features_extractor_class=DemoNormalizeExtractor)
    elif normalizer == "running":
        extractor = dict(
            features_extractor_class=NormalizeFeaturesExtractor,
            features_extractor_kwargs=dict(normalize_class=networks.RunningNorm),
        )
    else:
        raise ValueError(f"Unknown normalizer {normalizer!r}; valid: ['demo', 'running']")
    return dict(
        net_arch=dict(pi=list(POLICY_HIDDEN), vf=[int(w) for w in value_hidden]),
        activation_fn=POLICY_ACTIVATION,
        **extractor,
    )


def make_policy(
    observation_space: gym.Space, action_space: gym.Space, normalizer: str = "demo", value_hidden: Sequence[int] = ()
) -> ActorCriticPolicy:
    """A fresh ``ActorCriticPolicy`` with :func:`policy_kwargs` (its own optimizer is never used)."""
    return ActorCriticPolicy(
        observation_space,
        action_space,
        lr_schedule=lambda _: th.finfo(th.float32).max,  # imitation's BC does the same: its own optimizer is used
        **policy_kwargs(normalizer, value_hidden),
    )


def save_policy_state(policy: nn.Module, path: str | Path) -> None:
    """Writes ``policy``'s state dict (tensors only, loadable with ``weights_only=True``)."""
    th.save({k: v.detach().clone().cpu() for k, v in policy.state_dict().items()}, path)


def load_policy_state(policy: BasePolicy, path: str | Path) -> BasePolicy:
    """Loads a state dict written by :func:`save_policy_state` into ``policy``, in evaluation mode."""
    policy.load_state_dict(th.load(path, map_location="cpu", weights_only=True))
    policy.set_training_mode(False)
    return policy


def predict_latency_us(policy: BasePolicy, observation: np.ndarray, repeats: int = 200, warmup: int = 20) -> float:
    """Median wall-clock of ``policy.predict`` on one observation, deterministic, in microseconds."""
    obs = np.asarray(observation, dtype=np.float32)
    for _ in range(warmup):
        policy.predict(obs, deterministic=True)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        policy.predict(obs, deterministic=True)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e6)


def n_transitions(demos: Sequence[types.Trajectory]) -> int:
    """Number of state-action pairs in ``demos``."""
    return int(sum(len(t.acts) for t in demos))


def env_spaces(env_id: str) -> tuple[spaces.Box, spaces.Box, float]:
    """Observation space, action space and sample period (``env.unwrapped.dt``) of ``env_id``."""
    env = gym.make(env_id)
    try:
        return env.observation_space, env.action_space, float(env.unwrapped.dt)
    finally:
        env.close()


def _jsonable(value: Any) -> Any:
    """``value`` with tuples as lists and numpy scalars as Python numbers (for JSON and settings comparison)."""
    return json.loads(json.dumps(value, default=lambda o: o.item() if hasattr(o, "item") else str(o)))


# ---------------------------------------------------------------------------------------------------------- base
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
            ``settings``; plus what the method reports.

        Raises:
            ValueError: For empty demonstrations.
        """
        demos = list(demos)
        if not demos:
            raise ValueError(f"{self.name}: no demonstrations.")
        if log_dir is not None:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            logger = imit_logger.configure(str(log_dir), ["csv"])
        else:
            logger = imit_logger.configure(format_strs=[])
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
        if info.get("reused_seconds"):
            # Work taken from a companion fit (see companion()) is part of what this fit cost.
            info["own_fit_seconds"] = info["fit_seconds"]
            info["fit_seconds"] += info["reused_seconds"]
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


# ---------------------------------------------------------------------------------------------------------- RMBIL
def _gain_label(gain: float) -> str:
    return f"K={gain:g}"


class RMBILLearner(Learner):
    """RMBIL (``sb3_rmbil.RMBIL``), evaluated at several feedback gains ``K_n`` from one fit.

    Settings:
        preset: RMBIL preset name (``sb3_rmbil.presets.PRESETS``).
        overrides: Hyperparameter overrides (fields of ``sb3_rmbil.presets.RMBILConfig``).
        eval_gains: ``K_n`` values set at inference (``model.policy.gain = k``); one variant each, named
            ``rmbil[K=k]``. With a single gain the variant is just ``rmbil``.
        device: Torch device.
    """

    name = "rmbil"
    defaults: ClassVar[dict[str, Any]] = dict(preset="default", overrides={}, eval_gains=[0.1, 1.0, 10.0], device="cpu")

    def _overrides(self) -> dict[str, Any]:
        return {k: tuple(v) if isinstance(v, list) else v for k, v in self.settings["overrides"].items()}

    def _make_model(self, demos, env_id, seed, logger) -> RMBIL:
        obs_space, act_space, dt = env_spaces(env_id)
        return RMBIL(
            demos,
            observation_space=obs_space,
            action_space=act_space,
            rng=np.random.default_rng(seed),
            device=self.settings["device"],
            custom_logger=logger,
            preset=self.settings["preset"],
            sample_period=dt,
            **self._overrides(),
        )

    def _fit_info(self) -> dict[str, Any]:
        return dict(
            sample_period=self.model.sample_period,
            rmbil_config=self.model.config.to_dict(),
            phases=[dataclasses.asdict(r) for r in self.model.history],
        )

    def _fit(self, demos, env_id, seed, *, logger, progress_bar) -> dict[str, Any]:
        self.model = self._make_model(demos, env_id, seed, logger)
        self.model.learn(progress_bar=progress_bar)
        self._policy = self.model.policy
        return self._fit_info()

    def _gains(self) -> list[float]:
        gains = self.settings["eval_gains"]
        return [float(self.model.config.gain)] if gains is None else [float(g) for g in gains]

    def variants(self, purpose: str = "demos") -> Iterator[tuple[str, BasePolicy]]:
        """One variant per gain of ``eval_gains``; the policy's gain is restored afterwards."""
        del purpose
        gains = self._gains()
        saved = self.model.policy.gain
        try:
            for gain in gains:
                self.model.set_gain(gain)
                yield (self.name if len(gains) == 1 else f"{self.name}[{_gain_label(gain)}]"), self.model.policy
        finally:
            self.model.policy.gain = saved

    def save(self, directory: str | Path) -> None:
        """Writes ``rmbil.zip`` (``RMBIL.save``: hyperparameters, spaces and all weights, the dynamics included)."""
        self.model.save(Path(directory) / "rmbil.zip")

    def _load(self, directory: Path, env_id: str) -> None:
        self.model = RMBIL.load(directory / "rmbil.zip", device=self.settings["device"])
        self._policy = self.model.policy


#: ``RMBILConfig`` fields that shape phase 1 (the Neural ODE). Two fits with the same data, seed and these fields
#: train the same dynamics model, whatever their controller, noise and generator settings.
DYNAMICS_FIELDS: tuple[str, ...] = (
    "dynamics_hidden",
    "dynamics_structure",
    "activation",
    "solver",
    "rtol",
    "atol",
    "substeps",
    "adjoint",
    "horizon",
    "batch_size",
    "dynamics_lr",
    "lr_decay",
    "lr_decay_every",
    "dynamics_epochs",
    "dynamics_tol",
    "dynamics_weight_decay",
    "windows_per_epoch",
    "max_grad_norm",
)


class MBILLearner(RMBILLearner):
    """MBIL: RMBIL without noise injection, ``RMBIL(..., sigma_x=0)`` (phase 3 is skipped).

    Settings are RMBIL's, plus:

    * ``equalize_epochs``: when True (the default), the controller phase gets the robust phase's epochs too
      (``controller_epochs += robust_epochs``), so MBIL and RMBIL train the controller for the same number of epochs
      and the comparison isolates the noise. On Hopper this matters: with 15 fewer epochs MBIL reached 0.82
      normalized, with the same epochs 0.97 (``benchmarks/results/ablation_hopper``, variants ``ac`` and ``ac+40ep``).
      False gives the plain ``sigma_x=0`` ablation.
    * ``reuse_dynamics``: when True (the default), the harness first fits (or loads) the ``rmbil`` cell with the same
      env, demonstrations and seed, and MBIL starts from its Neural ODE instead of training its own (phase 1 is
      ``skipped`` in MBIL's phases; ``dynamics_from`` in the info names the fit it came from). Trained alone, the
      model would be the same one: same data, same seed, same phase-1 settings (:data:`DYNAMICS_FIELDS`, checked).
      The pair then differs only in the controller's training, which is what the comparison is about, and MBIL costs
      half as much. Its ``fit_seconds`` still counts the reused phase (``own_fit_seconds`` without it). Without a
      companion (``Learner.fit`` called directly) MBIL trains its own dynamics.

    ``eval_gains`` defaults to the training gain only.
    """

    name = "mbil"
    defaults: ClassVar[dict[str, Any]] = dict(
        preset="default", overrides={}, eval_gains=None, device="cpu", equalize_epochs=True, reuse_dynamics=True
    )

    def __init__(self, **settings: Any) -> None:
        super().__init__(**settings)
        self._donor: tuple[RMBIL, dict[str, Any], str] | None = None

    def _overrides(self) -> dict[str, Any]:
        overrides = {**super()._overrides(), "sigma_x": 0.0}
        if self.settings["equalize_epochs"]:
            from sb3_rmbil.presets import make_config

            cfg = make_config(self.settings["preset"], **{k: v for k, v in overrides.items() if k != "sigma_x"})
            overrides["controller_epochs"] = cfg.controller_epochs + cfg.robust_epochs
        return overrides

    def companion(self) -> str | None:
        """``"rmbil"`` with ``reuse_dynamics``: MBIL starts from that cell's Neural ODE."""
        return "rmbil" if self.settings["reuse_dynamics"] else None

    def use_companion(self, learner: Learner, info: dict[str, Any], directory: str | Path) -> None:
        """Takes the Neural ODE of a finished RMBIL fit of the same cell.

        Raises:
            TypeError: If ``learner`` is not an RMBIL learner.
            ValueError: If its phase-1 settings (:data:`DYNAMICS_FIELDS`) differ from this MBIL's.
        """
        if not isinstance(learner, RMBILLearner) or not hasattr(learner, "model"):
            raise TypeError(f"mbil reuses the dynamics of a fitted rmbil learner, got {type(learner).__name__}.")
        from sb3_rmbil.presets import make_config

        mine = make_config(self.settings["preset"], **self._overrides()).to_dict()
        theirs = learner.model.config.to_dict()
        differ = {k: (mine[k], theirs[k]) for k in DYNAMICS_FIELDS if mine[k] != theirs[k]}
        if differ:
            raise ValueError(
                f"mbil cannot reuse the Neural ODE of {directory}: its phase-1 settings differ {differ} (mbil, rmbil). "
                "Give both methods the same RMBIL configuration, or set reuse_dynamics=False for mbil."
            )
        self._donor = (learner.model, info, str(directory))

    def _fit(self, demos, env_id, seed, *, logger, progress_bar) -> dict[str, Any]:
        if self._donor is None:
            return {**super()._fit(demos, env_id, seed, logger=logger, progress_bar=progress_bar), "dynamics_from": None}
        donor, donor_info, directory = self._donor
        self.model = self._make_model(demos, env_id, seed, logger)
        if not math.isclose(donor.sample_period, self.model.sample_period):
            raise ValueError(
                f"mbil: the rmbil fit in {directory} has sample period {donor.sample_period}, "
                f"the env {self.model.sample_period}."
            )
        for part in ("obs_normalizer", "act_normalizer"):
            a, b = getattr(self.model, part).state_dict(), getattr(donor, part).state_dict()
            if any(not th.allclose(a[k], b[k].to(a[k])) for k in a):
                raise ValueError(
                    f"mbil: the rmbil fit in {directory} was trained on other demonstrations ({part} differs); "
                    "a companion fit must use the same cell."
                )
        self.model.dynamics.load_state_dict(donor.dynamics.state_dict())
        self.model.learn(progress_bar=progress_bar, dynamics_epochs=0)
        self._policy = self.model.policy
        donor_phase = next(p for p in donor_info["phases"] if p["phase"] == "dynamics")
        return dict(
            self._fit_info(),
            dynamics_from=dict(fit=directory, phase=donor_phase),
            reused_seconds=float(donor_phase["seconds"]),
        )


# ---------------------------------------------------------------------------------------------------------- BC
BC_DEFAULTS: dict[str, Any] = dict(n_batches=6000, batch_size=256, lr=1e-3, ent_weight=1e-3, l2_weight=0.0, log_interval=500)


def train_bc(
    demos: Sequence[types.Trajectory],
    observation_space: gym.Space,
    action_space: gym.Space,
    seed: int,
    settings: dict[str, Any],
    logger: imit_logger.HierarchicalLogger | None = None,
    progress_bar: bool = True,
) -> ActorCriticPolicy:
    """Fits a fresh 4 x 320 ELU policy with ``imitation``'s ``bc.BC`` (observations normalized with demo statistics).

    Args:
        demos: Trajectories to clone.
        observation_space: Env observation space.
        action_space: Env action space.
        seed: Seed of the initialisation and of the batch sampling.
        settings: ``n_batches``, ``batch_size``, ``lr``, ``ent_weight``, ``l2_weight``, ``log_interval``
            (see :data:`BC_DEFAULTS`).
        logger: imitation logger (quiet when None).
        progress_bar: Show BC's progress bar.

    Returns:
        The trained policy, in evaluation mode.
    """
    th.manual_seed(seed)
    transitions = rollout.flatten_trajectories(list(demos))
    policy = make_policy(observation_space, action_space, "demo")
    policy.features_extractor.set_statistics(transitions.obs)
    trainer = bc.BC(
        observation_space=observation_space,
        action_space=action_space,
        rng=np.random.default_rng(seed),
        policy=policy,
        demonstrations=transitions,
        batch_size=min(int(settings["batch_size"]), len(transitions)),
        optimizer_kwargs=dict(lr=float(settings["lr"])),
        ent_weight=float(settings["ent_weight"]),
        l2_weight=float(settings["l2_weight"]),
        device="cpu",
        custom_logger=logger or imit_logger.configure(format_strs=[]),
    )
    trainer.train(n_batches=int(settings["n_batches"]), progress_bar=progress_bar, log_interval=int(settings["log_interval"]))
    policy.set_training_mode(False)
    return policy


class BCLearner(Learner):
    """Behavioural cloning with ``imitation``'s ``bc.BC`` (log-likelihood + entropy loss); evaluated deterministic.

    Settings: see :data:`BC_DEFAULTS` (``n_batches`` gradient steps of ``batch_size``, Adam at ``lr``).
    """

    name = "bc"
    defaults: ClassVar[dict[str, Any]] = dict(BC_DEFAULTS)

    def _fit(self, demos, env_id, seed, *, logger, progress_bar) -> dict[str, Any]:
        obs_space, act_space, _ = env_spaces(env_id)
        self._policy = train_bc(demos, obs_space, act_space, seed, self.settings, logger, progress_bar)
        return dict(gradient_steps=int(self.settings["n_batches"]))

    def save(self, directory: str | Path) -> None:
        """Writes ``policy.pt`` (the state dict)."""
        save_policy_state(self.policy, Path(directory) / "policy.pt")

    def _load(self, directory: Path, env_id: str) -> None:
        obs_space, act_space, _ = env_spaces(env_id)
        self._policy = load_policy_state(make_policy(obs_space, act_space, "demo"), directory / "policy.pt")


# ---------------------------------------------------------------------------------------------------------- DART
class DARTLearner(BCLearner):
    """DART (Laskey et al., 2017) on ``imitation``'s BC: noise-injected expert rollouts labelled with clean actions.

    See :func:`benchmarks.dart.run_dart` for the loop. Settings are BC's (each round's fit) plus:

    * ``rounds``: noise-injection rounds (each: fit BC, re-estimate the noise covariance on held-out expert data, roll
      out the noisy expert); ``rounds + 1`` BC fits in all;
    * ``episodes_per_round``: noisy expert episodes per round (None: as many as there are demonstrations);
    * ``noise_scale``: multiplies the estimated covariance (DART's optional scaling; 1 is the plain estimate);
    * ``heldout_fraction``: share of the demonstrations held out for the first covariance estimate;
    * ``max_episode_steps``: time limit of the noisy rollouts (None: the env's own, 1000).
    """

    name = "dart"
    uses_expert = True
    uses_env = True
    defaults: ClassVar[dict[str, Any]] = dict(
        BC_DEFAULTS, rounds=2, episodes_per_round=None, noise_scale=1.0, heldout_fraction=0.2, max_episode_steps=None
    )

    def _fit(self, demos, env_id, seed, *, logger, progress_bar) -> dict[str, Any]:
        obs_space, act_space, _ = env_spaces(env_id)
        expert = experts.load(env_id)
        s = self.settings

        def fit_policy(trajs: Sequence[types.Trajectory], round_index: int) -> BasePolicy:
            with logger.accumulate_means(f"dart_round_{round_index}"):
                return train_bc(trajs, obs_space, act_space, seed + 7919 * round_index, s, logger, progress_bar)

        def make_venv(venv_seed: int) -> VecEnv:
            venv = DummyVecEnv([lambda: RolloutInfoWrapper(gym.make(env_id, max_episode_steps=s["max_episode_steps"]))])
            venv.seed(venv_seed)
            return venv

        result = dart.run_dart(
            demos,
            expert,
            fit_policy,
            make_venv,
            rounds=int(s["rounds"]),
            episodes_per_round=int(s["episodes_per_round"] or len(demos)),
            noise_scale=float(s["noise_scale"]),
            heldout_fraction=float(s["heldout_fraction"]),
            rng=np.random.default_rng(seed),
        )
        self._policy = result.policy
        return dict(
            env_steps=result.env_steps,
            expert_queries=result.expert_queries,
            gradient_steps=int(s["n_batches"]) * (int(s["rounds"]) + 1),
            dart_rounds=result.rounds,
            final_transitions=result.n_transitions,
        )


# ---------------------------------------------------------------------------------------------------------- GAIL
#: imitation's tuned GAIL hyperparameters for the seals MuJoCo envs (imitation 1.0.1,
#: ``imitation/scripts/config/tuned_hps/gail_seals_<env>_best_hp_eval.json``; seals/Hopper-v1, seals/Walker2d-v1,
#: seals/HalfCheetah-v1). ``rollout_steps`` is imitation's ``rl.batch_size`` (PPO's ``n_steps * n_envs``, over
#: imitation's default 8 envs). The tuned runs use a 64 x 64 policy and 10 M steps; here the policy is 4 x 320 ELU.
GAIL_TUNED: dict[str, dict[str, dict[str, Any]]] = {
    "Hopper": dict(
        ppo=dict(
            rollout_steps=4096,
            batch_size=512,
            clip_range=0.1,
            ent_coef=0.001255299425412744,
            gae_lambda=0.98,
            gamma=0.995,
            learning_rate=4.3984856156897565e-05,
            max_grad_norm=0.9,
            n_epochs=20,
            vf_coef=0.20315938606555833,
        ),
        disc=dict(demo_batch_size=128, gen_replay_buffer_capacity=4096, n_disc_updates_per_round=8),
    ),
    "Walker2d": dict(
        ppo=dict(
            rollout_steps=16384,
            batch_size=128,
            clip_range=0.4,
            ent_coef=0.0007566389899529574,
            gae_lambda=0.92,
            gamma=0.98,
            learning_rate=1.943992487657563e-05,
            max_grad_norm=0.6,
            n_epochs=20,
            vf_coef=0.6167177795726859,
        ),
        disc=dict(demo_batch_size=512, gen_replay_buffer_capacity=16384, n_disc_updates_per_round=16),
    ),
    "HalfCheetah": dict(
        ppo=dict(
            rollout_steps=4096,
            batch_size=64,
            clip_range=0.1,
            ent_coef=3.992371122209408e-06,
            gae_lambda=0.95,
            gamma=0.95,
            learning_rate=0.00026250519057717037,
            max_grad_norm=0.8,
            n_epochs=5,
            vf_coef=0.11483689492120866,
        ),
        disc=dict(demo_batch_size=8192, gen_replay_buffer_capacity=512, n_disc_updates_per_round=8),
    ),
}


def gail_tuned_settings(env_id: str) -> tuple[str, dict[str, dict[str, Any]]]:
    """The :data:`GAIL_TUNED` entry for ``env_id`` (by its base name, e.g. ``Hopper`` for ``Hopper-v4``).

    Falls back to Hopper's settings, with a warning, for an env without a tuned entry.

    Returns:
        ``(entry name, {"ppo": ..., "disc": ...})``.
    """
    base = env_id.split("/")[-1].split("-")[0]
    if base not in GAIL_TUNED:
        warnings.warn(f"No tuned GAIL settings for {env_id}; using Hopper's ({sorted(GAIL_TUNED)} are tuned).", stacklevel=2)
        base = "Hopper"
    return base, copy.deepcopy(GAIL_TUNED[base])


def _budget_label(steps: int) -> str:
    if steps % 1_000_000 == 0:
        return f"{steps // 1_000_000}M"
    if steps % 1000 == 0:
        return f"{steps // 1000}k"
    return str(steps)


def _adversarial_round_bar(enabled: bool) -> contextlib.AbstractContextManager:
    """Context in which imitation's adversarial ``train`` shows its per-round tqdm bar only if ``enabled``.

    ``AdversarialTrainer.train`` (imitation 1.0.1) always draws ``tqdm.tqdm(..., desc="round")`` and takes no switch
    for it; this swaps the ``tqdm`` that its module sees for one whose bars are disabled.
    """
    if enabled:
        return contextlib.nullcontext()
    quiet = pytypes.SimpleNamespace(tqdm=functools.partial(tqdm.tqdm, disable=True))
    return mock.patch.object(adversarial_common, "tqdm", quiet)


class GAILLearner(Learner):
    """GAIL with ``imitation``'s ``adversarial.gail.GAIL`` and an SB3 PPO generator (4 x 320 ELU policy).

    The generator is trained for ``total_timesteps`` environment steps. Every ``checkpoint_every`` steps (and at the
    end) the policy is saved and evaluated on ``checkpoint_eval_episodes`` episodes of the training env (seeds of their
    own, not the final evaluation's). :attr:`policy` is the checkpoint with the best mean return, as the paper chose
    its GAIL checkpoints. Those evaluation steps are reported apart from the training steps.

    Settings:
        total_timesteps: Environment-step budget of training.
        checkpoint_every: Steps between checkpoints (rounded up to whole GAIL rounds of ``rollout_steps``).
        checkpoint_eval_episodes: Episodes per checkpoint evaluation.
        robust_budgets: Checkpoint budgets (steps, multiples of ``checkpoint_every``) evaluated as extra variants
            ``gail[<budget>]`` in the robustness experiment; None: every checkpoint.
        n_envs: Parallel envs of the generator (imitation's default 8; ``DummyVecEnv``, one process).
        value_hidden: Hidden layers of PPO's value network (imitation's tuned runs: 64 x 64).
        tuned: ``"auto"`` (the :data:`GAIL_TUNED` entry of the env) or an entry name.
        ppo: Overrides of the tuned PPO settings (``rollout_steps`` = ``n_steps * n_envs``, and PPO's kwargs).
        disc: Overrides of the tuned discriminator settings (``demo_batch_size``, ``gen_replay_buffer_capacity``,
            ``n_disc_updates_per_round``).
    """

    name = "gail"
    uses_env = True
    defaults: ClassVar[dict[str, Any]] = dict(
        total_timesteps=1_000_000,
        checkpoint_every=100_000,
        checkpoint_eval_episodes=5,
        robust_budgets=None,
        n_envs=8,
        value_hidden=[64, 64],
        tuned="auto",
        ppo={},
        disc={},
    )

    def resolved(self, env_id: str) -> dict[str, Any]:
        """The PPO and discriminator settings used for ``env_id`` (tuned entry + overrides)."""
        s = self.settings
        if s["tuned"] == "auto":
            entry, tuned = gail_tuned_settings(env_id)
        else:
            if s["tuned"] not in GAIL_TUNED:
                raise ValueError(f"Unknown tuned GAIL entry {s['tuned']!r}; valid: {sorted(GAIL_TUNED)}")
            entry, tuned = s["tuned"], copy.deepcopy(GAIL_TUNED[s["tuned"]])
        tuned["ppo"].update(s["ppo"])
        tuned["disc"].update(s["disc"])
        return dict(entry=entry, **tuned)

    def _fit(self, demos, env_id, seed, *, logger, progress_bar) -> dict[str, Any]:
        s = self.settings
        cfg = self.resolved(env_id)
        ppo_cfg, disc_cfg = dict(cfg["ppo"]), dict(cfg["disc"])
        n_envs = int(s["n_envs"])
        rollout_steps = int(ppo_cfg.pop("rollout_steps"))
        if rollout_steps % n_envs:
            raise ValueError(f"GAIL: rollout_steps={rollout_steps} must be a multiple of n_envs={n_envs}.")
        total = int(s["total_timesteps"])
        if total < rollout_steps:
            raise ValueError(f"GAIL: total_timesteps={total} is below one round of rollout_steps={rollout_steps}.")
        venv = imit_util.make_vec_env(
            env_id, rng=np.random.default_rng(seed), n_envs=n_envs, post_wrappers=[lambda env, _: RolloutInfoWrapper(env)]
        )
        obs_space, act_space = venv.observation_space, venv.action_space
        gen = PPO(
            ActorCriticPolicy,
            venv,
            n_steps=rollout_steps // n_envs,
            policy_kwargs=policy_kwargs("running", s["value_hidden"]),
            seed=seed,
            device="cpu",
            verbose=0,
            **ppo_cfg,
        )
        reward_net = NormalizedRewardNet(
            BasicRewardNet(obs_space, act_space, normalize_input_layer=networks.RunningNorm), networks.RunningNorm
        )
        n_demo = n_transitions(demos)
        demo_batch = min(int(disc_cfg["demo_batch_size"]), n_demo)
        trainer = GAIL(
            demonstrations=demos,
            demo_batch_size=demo_batch,
            gen_replay_buffer_capacity=int(disc_cfg["gen_replay_buffer_capacity"]),
            n_disc_updates_per_round=int(disc_cfg["n_disc_updates_per_round"]),
            venv=venv,
            gen_algo=gen,
            reward_net=reward_net,
            custom_logger=logger,
            allow_variable_horizon=True,  # Hopper/Walker2d terminate on falling: episodes have variable length
        )
        round_steps = trainer.gen_train_timesteps
        n_rounds = total // round_steps
        every = int(s["checkpoint_every"])
        n_eval = int(s["checkpoint_eval_episodes"])
        self._checkpoints: list[dict[str, Any]] = []
        self._states: dict[str, dict[str, th.Tensor]] = {}
        eval_steps = 0
        next_budget = every

        def checkpoint(round_index: int) -> None:
            nonlocal eval_steps, next_budget
            steps = (round_index + 1) * round_steps
            if steps >= next_budget:
                budget = (steps // every) * every
                next_budget = budget + every
            elif round_index + 1 == n_rounds:
                budget = total
            else:
                return
            returns, lengths = evaluate_returns(
                gen.policy, env_id, n_eval, GAIL_CHECKPOINT_EVAL_SEED + 1000 * seed, n_envs=min(n_eval, 5)
            )
            eval_steps += int(sum(lengths))
            label = _budget_label(budget)
            self._states[label] = {k: v.detach().clone() for k, v in gen.policy.state_dict().items()}
            self._checkpoints.append(
                dict(
                    label=label,
                    budget=budget,
                    steps=steps,
                    eval_mean=float(np.mean(returns)),
                    eval_std=float(np.std(returns)),
                    eval_returns=[float(r) for r in returns],
                )
            )

        with _adversarial_round_bar(progress_bar):
            trainer.train(n_rounds * round_steps, callback=checkpoint)
        venv.close()
        best = max(self._checkpoints, key=lambda c: c["eval_mean"])
        self._best = best["label"]
        self._obs_space, self._act_space = obs_space, act_space
        self._policy = self._policy_from_state(self._states[self._best])
        return dict(
            env_steps=n_rounds * round_steps,
            checkpoint_eval_env_steps=eval_steps,
            gail_rounds=n_rounds,
            round_steps=round_steps,
            demo_batch_size=demo_batch,
            resolved=cfg,
            checkpoints=self._checkpoints,
            best_checkpoint=self._best,
        )

    def _policy_from_state(self, state: dict[str, th.Tensor]) -> ActorCriticPolicy:
        policy = make_policy(self._obs_space, self._act_space, "running", self.settings["value_hidden"])
        policy.load_state_dict(state)
        policy.set_training_mode(False)
        return policy

    def variants(self, purpose: str = "demos") -> Iterator[tuple[str, BasePolicy]]:
        """``gail`` (best checkpoint); for ``"robustness"`` also ``gail[<budget>]`` for each of ``robust_budgets``."""
        yield self.name, self.policy
        if purpose != "robustness":
            return
        budgets = self.settings["robust_budgets"]
        wanted = None if budgets is None else {_budget_label(int(b)) for b in budgets}
        for ckpt in self._checkpoints:
            if wanted is None or ckpt["label"] in wanted:
                yield f"{self.name}[{ckpt['label']}]", self._policy_from_state(self._states[ckpt["label"]])

    def save(self, directory: str | Path) -> None:
        """Writes ``checkpoints.json`` and one ``checkpoint_<label>.pt`` state dict per checkpoint."""
        directory = Path(directory)
        for label, state in self._states.items():
            th.save(state, directory / f"checkpoint_{label}.pt")
        with open(directory / "checkpoints.json", "x") as f:
            json.dump(dict(best=self._best, checkpoints=self._checkpoints), f, indent=1)

    def _load(self, directory: Path, env_id: str) -> None:
        with open(directory / "checkpoints.json") as f:
            meta = json.load(f)
        self._obs_space, self._act_space, _ = env_spaces(env_id)
        self._checkpoints, self._best = meta["checkpoints"], meta["best"]
        self._states = {
            c["label"]: th.load(directory / f"checkpoint_{c['label']}.pt", map_location="cpu", weights_only=True)
            for c in self._checkpoints
        }
        self._policy = self._policy_from_state(self._states[self._best])


# ---------------------------------------------------------------------------------------------------------- evaluation
def evaluate_returns(
    policy: BasePolicy,
    env_id: str,
    n_episodes: int,
    seed: int,
    *,
    ignore_termination: bool = False,
    max_episode_steps: int | None = None,
    n_envs: int = 10,
    callback: Callable[[dict[str, Any], dict[str, Any]], None] | None = None,
) -> tuple[list[float], list[int]]:
    """Per-episode returns and lengths of ``policy`` (deterministic) with SB3's ``evaluate_policy``.

    Args:
        policy: Any SB3 policy.
        env_id: Gymnasium id.
        n_episodes: Episodes to run.
        seed: Seed of the first reset of sub-env 0 (sub-env ``i`` gets ``seed + i``); the same seed gives the same
            initial states.
        ignore_termination: Wrap in ``sb3_rmbil.envs.IgnoreTermination`` (episodes run to the time limit, falls keep
            the +1 healthy bonus).
        max_episode_steps: Time limit (None: the env's own).
        n_envs: Sub-envs stepped together (batched ``predict``); SB3 spreads the episodes over them without bias.
        callback: Passed to ``evaluate_policy``: called after every counted step of every sub-env with its locals.
    """
    from sb3_rmbil.envs import IgnoreTermination

    def make() -> gym.Env:
        env = gym.make(env_id, max_episode_steps=max_episode_steps)
        if ignore_termination:
            env = IgnoreTermination(env)
        return Monitor(env)  # outermost, so it sees the episode as the evaluation does

    venv = DummyVecEnv([make] * max(1, min(n_envs, n_episodes)))
    venv.seed(seed)
    try:
        returns, lengths = evaluate_policy(
            policy,
            venv,
            n_eval_episodes=n_episodes,
            deterministic=True,
            return_episode_rewards=True,
            warn=False,
            callback=callback,
        )
    finally:
        venv.close()
    return [float(r) for r in returns], [int(n) for n in lengths]


# ---------------------------------------------------------------------------------------------------------- registry
#: Every method of the harness, by name.
METHODS: dict[str, type[Learner]] = {
    "rmbil": RMBILLearner,
    "mbil": MBILLearner,
    "bc": BCLearner,
    "dart": DARTLearner,
    "gail": GAILLearner,
}


def get_method(name: str) -> type[Learner]:
    """The learner class registered as ``name``.

    Raises:
        ValueError: For an unknown name, listing the valid ones.
    """
    if name not in METHODS:
        raise ValueError(f"Unknown method {name!r}; valid methods: {sorted(METHODS)}")
    return METHODS[name]


def make_learner(name: str, **settings: Any) -> Learner:
    """A learner of method ``name`` with ``settings`` overriding its defaults.

    Raises:
        ValueError: For an unknown method.
        TypeError: For an unknown setting.
    """
    return get_method(name)(**settings)


def parse_methods(spec: str | Sequence[str]) -> list[str]:
    """Method names from ``"rmbil,bc"`` (or a list), validated, duplicates dropped, order kept.

    Raises:
        ValueError: For an unknown name or an empty list.
    """
    names = [n.strip() for n in (spec.split(",") if isinstance(spec, str) else spec) if n.strip()]
    if not names:
        raise ValueError(f"No method given; valid methods: {sorted(METHODS)}")
    for name in names:
        get_method(name)
    return list(dict.fromkeys(names))
