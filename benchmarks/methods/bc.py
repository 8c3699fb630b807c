"""Behavioural cloning with ``imitation``'s ``bc.BC`` on the 4 x 320 ELU policy: its loss or the MSE of the mean
action, L2 weight decay, training length in passes over the data, and the epoch chosen on held-out demonstrations."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch as th
from imitation.algorithms import bc
from imitation.data import rollout, types
from imitation.util import logger as imit_logger
from imitation.util import util
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy

from benchmarks.methods.base import Learner, drop_legacy
from benchmarks.methods.evaluation import env_spaces
from benchmarks.methods.policies import (
    EnsemblePolicy,
    behind_space,
    flat_part,
    load_policy_state,
    make_ensemble,
    make_policy,
    read_policy_state,
    save_policy_state,
)
from benchmarks.seeds import MEMBER_SEED_STRIDE
from sb3_rmbil import goals
from sb3_rmbil.registry import Registry
from sb3_rmbil.save_util import write_atomically
from sb3_rmbil.training import quiet_logger

#: Every BC setting with its default (``BCLearner.defaults``). ``loss``, ``l2_weight``, ``n_epochs`` and ``n_members``
#: were chosen by the sweeps of ``benchmarks/results/bc_tuning`` (tuning seeds and stream of their own; see its README).
BC_DEFAULTS: dict[str, Any] = dict(
    loss="mse",
    normalizer="demo",
    n_members=5,
    n_epochs=100,
    n_batches=None,
    batch_size=256,
    lr=1e-3,
    ent_weight=1e-3,
    l2_weight=1e-4,
    validation_fraction=0.2,
    log_interval=500,
)


@dataclasses.dataclass
class MSELossCalculator:
    """imitation's BC loss hook with the squared error of the policy's mean action (deterministic BC).

    The L2 term is imitation's (``l2_weight * sum(w^2) / 2`` over the policy's parameters), whose gradient is that of
    Adam's coupled ``weight_decay=l2_weight``.
    """

    l2_weight: float

    def __call__(self, policy: ActorCriticPolicy, obs: Any, acts: Any) -> bc.BCTrainingMetrics:
        tensor_obs = util.safe_to_tensor(types.maybe_unwrap_dictobs(obs))
        acts = util.safe_to_tensor(acts)
        mse = th.mean((policy.get_distribution(tensor_obs).mode() - acts) ** 2)
        l2_norm = sum(th.sum(th.square(w)) for w in policy.parameters()) / 2
        l2_loss = self.l2_weight * l2_norm
        zero = th.zeros((), device=mse.device)
        return bc.BCTrainingMetrics(
            neglogp=zero, entropy=None, ent_loss=zero, prob_true_act=zero, l2_norm=l2_norm, l2_loss=l2_loss, loss=mse + l2_loss
        )


#: BC losses by name: imitation's Gaussian log-likelihood (+ entropy and L2 terms), or the MSE of the mean action.
LOSSES: Registry[Callable[[dict[str, Any]], Any]] = Registry(
    "BC loss",
    {
        "nll": lambda s: bc.BehaviorCloningLossCalculator(float(s["ent_weight"]), float(s["l2_weight"])),
        "mse": lambda s: MSELossCalculator(float(s["l2_weight"])),
    },
)


def as_float32(obs: np.ndarray | types.DictObs) -> np.ndarray | types.DictObs:
    """Observations as float32: an array, or every array of a ``DictObs``."""
    if isinstance(obs, types.DictObs):
        return obs.map_arrays(lambda a: np.asarray(a, dtype=np.float32))
    return np.asarray(obs, dtype=np.float32)


def split_heldout(
    demos: Sequence[types.Trajectory], fraction: float
) -> tuple[list[types.Trajectory], np.ndarray | types.DictObs, np.ndarray]:
    """Splits demonstrations into a training part and held-out states.

    With two or more trajectories, the last ``max(1, round(fraction * n))`` (at most ``n - 1``) are held out whole;
    with one, its last ``fraction`` of the steps.

    Returns:
        ``(training trajectories, held-out observations, held-out recorded actions)``; the observations are a
        ``DictObs`` when the trajectories' are.

    Raises:
        ValueError: For a fraction outside (0, 1) or a trajectory too short to split.
    """
    if not 0 < fraction < 1:
        raise ValueError(f"heldout_fraction must be in (0, 1), got {fraction}")
    demos = list(demos)
    if len(demos) >= 2:
        n_held = min(max(1, round(fraction * len(demos))), len(demos) - 1)
        train, held = demos[:-n_held], demos[-n_held:]
        obs = as_float32(types.concatenate_maybe_dictobs([t.obs[:-1] for t in held]))
        acts = np.concatenate([np.asarray(t.acts, dtype=np.float32) for t in held])
        return train, obs, acts
    (traj,) = demos
    T = len(traj.acts)
    if T < 2:
        raise ValueError("a single demonstration needs at least 2 steps to hold some out.")
    k = min(max(1, int(round(T * (1 - fraction)))), T - 1)
    train = [types.Trajectory(obs=traj.obs[: k + 1], acts=traj.acts[:k], infos=None, terminal=False)]
    return train, as_float32(traj.obs[k:T]), np.asarray(traj.acts[k:], dtype=np.float32)


def action_mse(policy: BasePolicy, obs: np.ndarray, acts: np.ndarray) -> float:
    """Mean squared error of ``policy``'s deterministic actions on ``obs`` against ``acts`` (raw units, unclipped)."""
    with th.no_grad():
        mean = policy._predict(th.as_tensor(obs), deterministic=True).numpy()
    return float(np.mean((mean - np.asarray(acts)) ** 2))


@dataclasses.dataclass
class BCFit:
    """A fitted BC policy and how it was selected.

    Attributes:
        policy: The policy (evaluation mode): an ``ActorCriticPolicy``, or an :class:`EnsemblePolicy` of
            ``n_members`` of them.
        gradient_steps: Batches trained (all members).
        selected_epoch: The epoch whose weights were kept (lowest held-out action MSE), or None without selection;
            with several members, member 0's (``members`` has every member's).
        validation_mse: Held-out action MSE of the kept weights, of the ensemble's mean action with several members
            (None without a validation split).
        validation_curve: Held-out action MSE after each epoch (member 0).
        members: Per member: ``seed``, ``selected_epoch``, ``validation_mse``, ``validation_curve`` and ``seconds``.
        resumed: Members loaded from the fit's checkpoint folder instead of trained (see :func:`train_bc`).
        resumed_seconds: The training time those members had cost when they were trained.
        seconds: Training time of every member, the resumed ones' as they were measured when trained.
    """

    policy: BasePolicy
    gradient_steps: int
    selected_epoch: int | None = None
    validation_mse: float | None = None
    validation_curve: list[float] = dataclasses.field(default_factory=list)
    members: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    resumed: list[int] = dataclasses.field(default_factory=list)
    resumed_seconds: float = 0.0
    seconds: float = 0.0


def train_bc(
    demos: Sequence[types.Trajectory],
    observation_space: gym.Space,
    action_space: gym.Space,
    seed: int,
    settings: dict[str, Any],
    logger: imit_logger.HierarchicalLogger | None = None,
    progress_bar: bool = True,
    checkpoint_dir: str | os.PathLike | None = None,
) -> BCFit:
    """Fits ``n_members`` fresh 4 x 320 ELU policies with ``imitation``'s ``bc.BC`` (observations normalized with
    demo statistics, unless ``normalizer="none"``); with more than one, the policy is their :class:`EnsemblePolicy`
    (mean action).

    With ``validation_fraction > 0`` that share of the demonstrations (whole trajectories when there are two or more)
    is held out, and each member keeps the weights of its epoch with the lowest held-out action MSE: model selection
    without any environment return. The statistics of the input normalization are those of the training part. Every
    member trains on the same data; only its initialisation and batch order (its seed) differ.

    On a goal-conditioned ``Dict`` space the policy is trained on RMBIL's flat state ``[observation, desired_goal]``
    (:func:`sb3_rmbil.goals.flatten`) and returned behind the ``Dict`` space (:func:`behind_space`), so BC sees what
    RMBIL sees and ``predict`` takes the env's dict observations.

    Args:
        demos: Trajectories to clone (``DictObs`` observations on a goal-conditioned space).
        observation_space: Env observation space.
        action_space: Env action space.
        seed: Seed of the initialisation and of the batch sampling (member ``m``: ``seed + m * MEMBER_SEED_STRIDE``).
        settings: See :data:`BC_DEFAULTS`: ``loss`` (:data:`LOSSES`), ``normalizer`` (a name of
            :data:`benchmarks.methods.policies.NORMALIZERS`: ``"demo"``, the training part's statistics, or ``"none"``),
            ``n_members``, ``n_epochs`` passes over the training part (or ``n_batches`` batches when set),
            ``batch_size``, ``lr``, ``l2_weight`` (L2 on the weights, both losses), ``ent_weight`` (``"nll"`` only),
            ``validation_fraction``, ``log_interval``.
        logger: imitation logger (quiet when None).
        progress_bar: Show BC's progress bar.
        checkpoint_dir: When given, each finished member is saved there at once (``bc_member<m>_seed<s>.pt``), and
            a member whose file is already there is loaded instead of trained, so an interrupted fit resumes without
            losing the members it finished. A file of another fit (other data or settings) is refused.

    Returns:
        A :class:`BCFit`.

    Raises:
        ValueError: For ``n_members < 1``, or a member file in ``checkpoint_dir`` from another fit.
    """
    n_members = int(settings.get("n_members", 1))
    if n_members < 1:
        raise ValueError(f"n_members must be at least 1, got {n_members}")
    if isinstance(observation_space, gym.spaces.Dict):
        demos, env_space = goals.flatten_demonstrations(list(demos), goals.check_goal_space(observation_space), False)
        flat = goals.flat_space(env_space)
        fit = train_bc(demos, flat, action_space, seed, settings, logger, progress_bar, checkpoint_dir)
        fit.policy = behind_space(fit.policy, env_space)
        return fit
    fraction = float(settings["validation_fraction"])
    train, val_obs, val_acts = split_heldout(demos, fraction) if fraction > 0 else (list(demos), None, None)
    transitions = rollout.flatten_trajectories(train)
    seeds = [seed + m * MEMBER_SEED_STRIDE for m in range(n_members)]
    folder = None if checkpoint_dir is None else Path(checkpoint_dir)
    fingerprint = _member_fingerprint(transitions, val_obs, val_acts, settings)
    fits, resumed = [], []
    for m, s in enumerate(seeds):
        path = None if folder is None else folder / f"bc_member{m}_seed{s}.pt"
        if path is not None and path.exists():
            fits.append(_load_member(path, fingerprint, observation_space, action_space))
            resumed.append(m)
            continue
        fit = _train_member(transitions, val_obs, val_acts, observation_space, action_space, s, settings, logger, progress_bar)
        if path is not None:
            _save_member(path, fit, fingerprint)
        fits.append(fit)
    members = [
        dict(
            seed=s,
            selected_epoch=f.selected_epoch,
            validation_mse=f.validation_mse,
            validation_curve=f.validation_curve,
            seconds=f.seconds,
        )
        for s, f in zip(seeds, fits, strict=True)
    ]
    resumed_seconds = sum(fits[m].seconds for m in resumed)
    first = fits[0]
    if n_members == 1:
        return dataclasses.replace(first, members=members, resumed=resumed, resumed_seconds=resumed_seconds)
    policy = EnsemblePolicy([f.policy for f in fits])
    policy.set_training_mode(False)
    mse = action_mse(policy, val_obs, val_acts) if val_obs is not None else None
    return BCFit(
        policy,
        sum(f.gradient_steps for f in fits),
        first.selected_epoch,
        mse,
        first.validation_curve,
        members,
        resumed,
        resumed_seconds,
        sum(f.seconds for f in fits),
    )


def array_digest(arrays: Iterable[np.ndarray | None]) -> str:
    """SHA-256 of ``arrays`` as float32 bytes, in order (None skipped): what a checkpoint of a fit records of its data,
    so that a checkpoint of other data is refused."""
    digest = hashlib.sha256()
    for array in arrays:
        if array is not None:
            digest.update(np.ascontiguousarray(array, dtype=np.float32).tobytes())
    return digest.hexdigest()


#: Settings that do not change what a member learns: a member file written under other values still resumes.
_NOT_IN_MEMBER: frozenset[str] = frozenset({"n_members", "log_interval"})
#: Settings added after run folders and member files were first written, at the value those were trained with.
_LEGACY: dict[str, Any] = dict(normalizer="demo")


def _member_fingerprint(
    transitions: types.Transitions, val_obs: np.ndarray | None, val_acts: np.ndarray | None, settings: dict[str, Any]
) -> dict[str, Any]:
    """What a member file must match to resume: the member's settings and a digest of its training and held-out data."""
    digest = array_digest((transitions.obs, transitions.acts, val_obs, val_acts))
    kept = {k: v for k, v in settings.items() if k not in _NOT_IN_MEMBER}
    return json.loads(json.dumps(dict(settings=kept, data_sha256=digest, n_transitions=len(transitions))))


def _comparable_fingerprint(fingerprint: dict[str, Any]) -> dict[str, Any]:
    """``fingerprint`` without the settings at their :data:`_LEGACY` value, so that a member file written before such
    a setting existed resumes a fit that uses its old value, and only that one."""
    return {**fingerprint, "settings": drop_legacy(fingerprint["settings"], _LEGACY)}


def _save_member(path: Path, fit: BCFit, fingerprint: dict[str, Any]) -> None:
    """Writes one trained member (weights, selection and cost) with the fingerprint of its fit, atomically."""
    meta = dict(
        fingerprint=fingerprint,
        gradient_steps=fit.gradient_steps,
        selected_epoch=fit.selected_epoch,
        validation_mse=fit.validation_mse,
        validation_curve=fit.validation_curve,
        seconds=fit.seconds,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().clone().cpu() for k, v in fit.policy.state_dict().items()}
    write_atomically(path, lambda tmp: th.save(dict(state=state, meta=json.dumps(meta)), tmp))


def _load_member(path: Path, fingerprint: dict[str, Any], observation_space: gym.Space, action_space: gym.Space) -> BCFit:
    """A member written by :func:`_save_member`, refused when it belongs to another fit."""
    stored = th.load(path, map_location="cpu", weights_only=True)
    meta = json.loads(stored["meta"])
    if _comparable_fingerprint(meta["fingerprint"]) != _comparable_fingerprint(fingerprint):
        raise ValueError(
            f"{path} holds a BC member of another fit (other data or settings); remove it, or give the fit another "
            "checkpoint folder."
        )
    normalizer = fingerprint["settings"].get("normalizer", "demo")
    policy = load_policy_state(make_policy(observation_space, action_space, normalizer), stored["state"])
    return BCFit(
        policy,
        int(meta["gradient_steps"]),
        meta["selected_epoch"],
        meta["validation_mse"],
        meta["validation_curve"],
        seconds=float(meta["seconds"]),
    )


def _train_member(
    transitions: types.Transitions,
    val_obs: np.ndarray | None,
    val_acts: np.ndarray | None,
    observation_space: gym.Space,
    action_space: gym.Space,
    seed: int,
    settings: dict[str, Any],
    logger: imit_logger.HierarchicalLogger | None,
    progress_bar: bool,
) -> BCFit:
    """One policy of :func:`train_bc`: ``bc.BC`` on ``transitions``, the epoch kept by held-out action MSE."""
    start = time.perf_counter()
    th.manual_seed(seed)
    normalizer = settings.get("normalizer", "demo")
    policy = make_policy(observation_space, action_space, normalizer)
    if normalizer == "demo":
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
        custom_logger=logger or quiet_logger(),
    )
    trainer.loss_calculator = LOSSES.get(settings["loss"])(settings)
    curve: list[float] = []
    best: dict[str, Any] = {}

    def select() -> None:
        if val_obs is None:
            return
        curve.append(action_mse(policy, val_obs, val_acts))
        if curve[-1] <= min(curve):
            best.update(epoch=len(curve), state={k: v.detach().clone() for k, v in policy.state_dict().items()})

    batches_per_epoch = -(-len(transitions) // trainer.minibatch_size)
    if settings["n_batches"] is not None:
        length = dict(n_batches=int(settings["n_batches"]))
        steps = int(settings["n_batches"])
    else:
        length = dict(n_epochs=int(settings["n_epochs"]))
        steps = int(settings["n_epochs"]) * batches_per_epoch
    trainer.train(**length, on_epoch_end=select, progress_bar=progress_bar, log_interval=int(settings["log_interval"]))
    if val_obs is not None:
        if not curve or curve[-1] != action_mse(policy, val_obs, val_acts):  # n_batches may end mid-epoch
            select()
        policy.load_state_dict(best["state"])
    policy.set_training_mode(False)
    return BCFit(policy, steps, best.get("epoch"), min(curve) if curve else None, curve, seconds=time.perf_counter() - start)


class BCLearner(Learner):
    """Behavioural cloning with ``imitation``'s ``bc.BC``; evaluated deterministic (an ensemble's mean action).

    Settings: see :data:`BC_DEFAULTS` and :func:`train_bc` (loss, ensemble size, training length in passes over the
    data, L2 weight decay, and the held-out split whose action error selects the epoch). Each finished member is kept
    in :attr:`work_dir` when the harness sets it, and an interrupted fit resumes from those.
    """

    name = "bc"
    defaults: ClassVar[dict[str, Any]] = dict(BC_DEFAULTS)
    legacy: ClassVar[dict[str, Any]] = _LEGACY

    def _fit(self, demos, env_id, seed, *, logger, progress_bar) -> dict[str, Any]:
        obs_space, act_space, _ = env_spaces(env_id)
        fit = train_bc(demos, obs_space, act_space, seed, self.settings, logger, progress_bar, self.work_dir)
        self._policy = fit.policy
        info = dict(
            gradient_steps=fit.gradient_steps,
            selected_epoch=fit.selected_epoch,
            validation_mse=fit.validation_mse,
            validation_curve=fit.validation_curve,
        )
        if len(fit.members) > 1:
            info["members"] = fit.members
        if fit.resumed:
            info.update(resumed_members=fit.resumed, resumed_seconds=fit.resumed_seconds)
        return info

    def save(self, directory: str | Path) -> None:
        """Writes ``policy.pt`` (the state dict of the policy on the flat state)."""
        save_policy_state(flat_part(self.policy), Path(directory) / "policy.pt")

    def _load(self, directory: Path, env_id: str) -> None:
        env_space, act_space, _ = env_spaces(env_id)
        obs_space = goals.flat_space(env_space) if isinstance(env_space, gym.spaces.Dict) else env_space
        state = read_policy_state(directory / "policy.pt")
        # The file says what it holds (fits written before ``n_members`` existed have no such setting).
        n_members = len({k.split(".")[1] for k in state if k.startswith("members.")})
        normalizer = self.settings.get("normalizer", "demo")
        if n_members:
            fresh = make_ensemble(obs_space, act_space, n_members, normalizer)
        else:
            fresh = make_policy(obs_space, act_space, normalizer)
        self._policy = behind_space(load_policy_state(fresh, state), env_space)
