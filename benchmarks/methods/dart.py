"""DART (Laskey et al., "DART: Noise Injection for Robust Imitation Learning", CoRL 2017) on top of a BC fit.

The supervisor (the shipped expert) is rolled out with Gaussian noise on its actions, every visited state is labelled
with the supervisor's clean (deterministic) action, the labelled rollouts are aggregated with the demonstrations, and
the learner is refitted. The noise covariance is set from the learner's own error on held-out supervisor data, DART's
update for a Gaussian noise model:

    Sigma = scale * E_x[(pi_learner(x) - pi_expert(x)) (pi_learner(x) - pi_expert(x))^T]

(:func:`estimate_noise_covariance`; an uncentred second moment, i.e. the error covariance when the learner is unbiased).
"Held out" means data the learner being assessed was not fitted on: the loop of :func:`run_dart` is

1. split the demonstrations into a training part and a held-out part (whole trajectories when there are at least two,
   else the last ``heldout_fraction`` of the single one);
2. for each round ``k``: fit the learner on the data so far minus the newest batch, estimate ``Sigma_k`` on the newest
   batch (round 0: the held-out demonstrations; round ``k > 0``: the noisy rollouts of round ``k - 1``), then roll out
   the supervisor with noise ``N(0, Sigma_k)`` for ``episodes_per_round`` episodes, labelled with clean actions;
3. fit the final learner on the demonstrations and every labelled rollout.

So ``rounds + 1`` fits in all. Expert queries: one per state visited by the noisy supervisor (the clean action it
computes there is both the mean it executes around and the label), plus one per held-out demonstration state.

A fit can take hours (Walker2d with 50 demonstrations: about 2 h on one core), so with a checkpoint folder each finished
round (its labelled rollouts, counts and the generator's state) and each finished member of the final fit are kept
there, and an interrupted fit resumes from them, to the same result as an uninterrupted one.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from imitation.data import rollout, types
from imitation.data.wrappers import RolloutInfoWrapper
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from benchmarks.methods.bc import (
    BC_DEFAULTS,
    BCLearner,
    array_digest,
    as_float32,
    split_heldout,
    train_bc,
)
from benchmarks.methods.evaluation import env_spaces
from sb3_rmbil import experts
from sb3_rmbil.save_util import write_atomically


def estimate_noise_covariance(learner_actions: np.ndarray, expert_actions: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """DART's noise covariance: ``scale * mean_i (a_i - u_i)(a_i - u_i)^T`` over held-out states.

    Args:
        learner_actions: The learner's actions on held-out states, ``(N, act_dim)``.
        expert_actions: The expert's clean actions on the same states, ``(N, act_dim)``.
        scale: DART's optional scaling of the estimate (1: the plain estimate).

    Returns:
        The ``(act_dim, act_dim)`` covariance (symmetric, positive semi-definite).

    Raises:
        ValueError: For mismatched or empty inputs, or a negative scale.
    """
    a = np.asarray(learner_actions, dtype=np.float64)
    u = np.asarray(expert_actions, dtype=np.float64)
    if a.ndim != 2 or a.shape != u.shape or len(a) == 0:
        raise ValueError(f"need two (N, act_dim) arrays of equal shape with N > 0, got {a.shape} and {u.shape}")
    if scale < 0:
        raise ValueError(f"scale must be >= 0, got {scale}")
    err = a - u
    cov = err.T @ err / len(err)
    return scale * 0.5 * (cov + cov.T)


def covariance_factor(cov: np.ndarray) -> np.ndarray:
    """A matrix ``L`` with ``L @ L.T == cov`` for a positive semi-definite ``cov`` (eigenvalues clipped at 0)."""
    values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    return vectors * np.sqrt(np.clip(values, 0.0, None))


def _rows(obs: np.ndarray | types.DictObs | dict[str, np.ndarray]) -> np.ndarray:
    """Observations as one 2-D array (a dict's or ``DictObs``'s arrays side by side, in key order): what the
    alignment of :func:`collect_noisy` compares."""
    if isinstance(obs, (dict, types.DictObs)):
        get = obs.__getitem__ if isinstance(obs, dict) else obs.get
        return np.concatenate([np.asarray(get(k)) for k in sorted(obs.keys())], axis=-1)
    return np.asarray(obs)


class NoisyExpert:
    """A policy callable for ``imitation.data.rollout``: the expert's clean action plus ``N(0, Sigma)``, clipped.

    Every call queries the expert once per observation and records ``(observation, clean action)``, so the visited
    states can be labelled without asking the expert again.

    Args:
        expert: The supervisor (``predict(obs, deterministic=True)`` gives its clean action).
        cov: Noise covariance ``Sigma`` on the actions.
        action_space: Executed actions are clipped to it.
        rng: Noise generator.
    """

    def __init__(self, expert: BasePolicy, cov: np.ndarray, action_space: spaces.Box, rng: np.random.Generator) -> None:
        self.expert = expert
        self.factor = covariance_factor(np.asarray(cov, dtype=np.float64))
        self.low, self.high = action_space.low, action_space.high
        self.rng = rng
        self.queries = 0
        self.observations: list[np.ndarray | types.DictObs] = []
        self.labels: list[np.ndarray] = []

    def __call__(
        self, observations: np.ndarray, states: Any = None, episode_starts: np.ndarray | None = None
    ) -> tuple[np.ndarray, None]:
        """Noisy actions for a batch of observations (imitation's ``PolicyCallable``)."""
        del states, episode_starts
        clean, _ = self.expert.predict(observations, deterministic=True)
        clean = np.asarray(clean, dtype=np.float64)
        self.queries += len(clean)
        self.observations.append(
            types.DictObs({k: np.array(v, copy=True) for k, v in observations.items()})
            if isinstance(observations, dict)
            else np.array(observations, copy=True)
        )
        self.labels.append(clean.copy())
        noise = self.rng.standard_normal(clean.shape) @ self.factor.T
        return np.clip(clean + noise, self.low, self.high).astype(np.float32), None


def expert_actions(expert: BasePolicy, observations: np.ndarray | types.DictObs, batch: int = 4096) -> np.ndarray:
    """The expert's clean actions on ``observations`` (``(N, obs_dim)``, or a ``DictObs`` of ``N``)."""
    out = [
        expert.predict(types.maybe_unwrap_dictobs(observations[i : i + batch]), deterministic=True)[0]
        for i in range(0, len(observations), batch)
    ]
    return np.concatenate(out).astype(np.float32)


def collect_noisy(
    expert: BasePolicy, cov: np.ndarray, venv: VecEnv, n_episodes: int, rng: np.random.Generator
) -> tuple[list[types.Trajectory], int, int, list[float]]:
    """Rolls out the noisy expert with ``imitation``'s rollout and labels every state with its clean action.

    Args:
        expert: The supervisor.
        cov: Noise covariance.
        venv: Env to roll out in (wrapped in ``RolloutInfoWrapper``).
        n_episodes: Episodes to collect.
        rng: Noise and rollout generator.

    Returns:
        ``(trajectories with clean-action labels, expert queries, env steps, noisy episode returns)``.
    """
    noisy = NoisyExpert(expert, cov, venv.action_space, rng)
    trajs = rollout.generate_trajectories(noisy, venv, rollout.make_sample_until(min_episodes=n_episodes), rng=rng)
    log_obs, log_labels = types.concatenate_maybe_dictobs(noisy.observations), np.concatenate(noisy.labels)
    log_rows = _rows(log_obs)
    start_of = {row.tobytes(): i for i, row in enumerate(log_rows)}  # reset states are continuous draws: unique
    labelled = []
    for traj in trajs:  # imitation shuffles the finished episodes: find each one's steps in the query log
        steps = _rows(traj.obs[:-1]).astype(log_rows.dtype, copy=False)
        i, T = start_of.get(steps[0].tobytes(), -1), len(traj.acts)
        if i < 0 or not np.array_equal(log_rows[i : i + T], steps):
            raise RuntimeError("DART: could not align the rollout with the expert's query log.")
        labelled.append(
            types.Trajectory(
                obs=as_float32(traj.obs),
                acts=log_labels[i : i + T].astype(np.float32),
                infos=None,
                terminal=traj.terminal,
            )
        )
    returns = [float(np.sum(t.rews)) for t in trajs]
    return labelled, noisy.queries, int(sum(len(t.acts) for t in trajs)), returns


@dataclass
class DARTResult:
    """What :func:`run_dart` produced.

    Attributes:
        policy: The final learner.
        env_steps: Environment steps of the noisy rollouts.
        expert_queries: Expert actions requested (rollouts and held-out labels).
        n_transitions: Transitions the final learner was fitted on.
        rounds: Per round: the noise covariance, its per-dimension std, the learner's held-out action MSE, the
            rollouts' episodes, steps and returns, and the round's seconds (its fit and rollouts).
        resumed_rounds: Rounds loaded from the checkpoint folder instead of run (their fits were not repeated).
    """

    policy: BasePolicy
    env_steps: int = 0
    expert_queries: int = 0
    n_transitions: int = 0
    rounds: list[dict[str, Any]] = field(default_factory=list)
    resumed_rounds: list[int] = field(default_factory=list)


def save_trajectories(path: str | os.PathLike, trajectories: Sequence[types.Trajectory]) -> None:
    """Writes observations, actions and terminal flags of ``trajectories`` to one ``.npz`` file, dtypes kept.

    ``imitation.data.serialize`` would do, but its round trip turns float32 observations into float64 and it refuses
    ``DictObs``; this keeps each array as it is (a ``DictObs``'s arrays by key), so a resumed fit trains on the same
    bytes. Infos and rewards are not kept (DART's labelled rollouts have none).
    """
    arrays: dict[str, np.ndarray] = {"n": np.asarray(len(trajectories))}
    for i, traj in enumerate(trajectories):
        if isinstance(traj.obs, types.DictObs):
            arrays.update({f"t{i}_obs__{k}": np.asarray(traj.obs.get(k)) for k in traj.obs.keys()})
        else:
            arrays[f"t{i}_obs"] = np.asarray(traj.obs)
        arrays[f"t{i}_acts"], arrays[f"t{i}_terminal"] = np.asarray(traj.acts), np.asarray(traj.terminal)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def load_trajectories(path: str | os.PathLike) -> list[types.Trajectory]:
    """The trajectories written by :func:`save_trajectories`."""
    with np.load(path) as data:
        out = []
        for i in range(int(data["n"])):
            dict_keys = [name.split("__", 1)[1] for name in data.files if name.startswith(f"t{i}_obs__")]
            obs = types.DictObs({k: data[f"t{i}_obs__{k}"] for k in dict_keys}) if dict_keys else data[f"t{i}_obs"]
            out.append(types.Trajectory(obs=obs, acts=data[f"t{i}_acts"], infos=None, terminal=bool(data[f"t{i}_terminal"])))
    return out


class _RoundStore:
    """Finished DART rounds in a checkpoint folder: ``dart_round<k>.npz`` (the labelled rollouts) and
    ``dart_round<k>.json`` (the round's record, counts, the generator's state after it, and the fit's fingerprint),
    the JSON written last, so a round counts as finished only once both are complete."""

    def __init__(self, folder: Path | None, fingerprint: dict[str, Any]) -> None:
        self.folder, self.fingerprint = folder, json.loads(json.dumps(fingerprint))

    def load(self, k: int) -> tuple[dict[str, Any], list[types.Trajectory]] | None:
        if self.folder is None or not (self.folder / f"dart_round{k}.json").exists():
            return None
        state = json.loads((self.folder / f"dart_round{k}.json").read_text())
        if state["fingerprint"] != self.fingerprint:
            raise ValueError(
                f"{self.folder / f'dart_round{k}.json'} holds a DART round of another fit (other demonstrations or "
                "settings); remove it, or give the fit another checkpoint folder."
            )
        return state, load_trajectories(self.folder / f"dart_round{k}.npz")

    def save(self, k: int, state: dict[str, Any], trajectories: Sequence[types.Trajectory]) -> None:
        if self.folder is None:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        write_atomically(self.folder / f"dart_round{k}.npz", lambda f: save_trajectories(f, trajectories))
        record = json.dumps(dict(state, fingerprint=self.fingerprint))
        write_atomically(self.folder / f"dart_round{k}.json", lambda f: f.write_text(record))


def run_dart(
    demos: Sequence[types.Trajectory],
    expert: BasePolicy,
    fit_policy: Callable[[Sequence[types.Trajectory], int], BasePolicy],
    make_venv: Callable[[int], VecEnv],
    *,
    rounds: int = 2,
    episodes_per_round: int = 1,
    noise_scale: float = 1.0,
    heldout_fraction: float = 0.2,
    rng: np.random.Generator | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
    checkpoint_key: dict[str, Any] | None = None,
) -> DARTResult:
    """Runs DART (see the module docstring for the loop).

    Args:
        demos: Expert demonstrations.
        expert: The supervisor, queried for clean actions.
        fit_policy: ``fit_policy(trajectories, round_index)`` returns a freshly fitted learner.
        make_venv: ``make_venv(seed)`` returns a 1-env ``VecEnv`` (with ``RolloutInfoWrapper``) for the rollouts.
        rounds: Noise-injection rounds (0: plain BC on the demonstrations).
        episodes_per_round: Noisy episodes per round.
        noise_scale: Scale of the covariance estimate.
        heldout_fraction: Share of the demonstrations held out for the first estimate.
        rng: Random generator (noise, env seeds).
        checkpoint_dir: When given, each finished round is kept there, and a round found there is loaded instead of
            run (its fit is not repeated, the generator continues from its saved state). Rounds of other
            demonstrations or settings are refused. The final fit is ``fit_policy``'s own (see
            :class:`DARTLearner`, which keeps its members in the same folder).
        checkpoint_key: What else the rounds depend on and a resumed round must match (JSON-able; the learner's
            settings, env and seed).

    Returns:
        A :class:`DARTResult`.

    Raises:
        ValueError: For ``rounds < 0`` or ``episodes_per_round < 1``, or a round in ``checkpoint_dir`` of another fit.
    """
    rng = rng if rng is not None else np.random.default_rng()
    demos = list(demos)
    if rounds < 0 or episodes_per_round < 1:
        raise ValueError(f"need rounds >= 0 and episodes_per_round >= 1, got {rounds} and {episodes_per_round}")
    if rounds == 0:
        return DARTResult(fit_policy(demos, 0), n_transitions=int(sum(len(t.acts) for t in demos)))
    store = _RoundStore(
        None if checkpoint_dir is None else Path(checkpoint_dir),
        dict(
            demos_sha256=array_digest(a for t in demos for a in (_rows(t.obs), t.acts)),
            rounds=rounds,
            episodes_per_round=episodes_per_round,
            noise_scale=noise_scale,
            heldout_fraction=heldout_fraction,
            key=checkpoint_key,
        ),
    )
    data, held_obs, _ = split_heldout(demos, heldout_fraction)
    held_labels = expert_actions(expert, held_obs)
    result = DARTResult(policy=None, expert_queries=len(held_obs))  # type: ignore[arg-type]
    newest: list[types.Trajectory] = []
    for k in range(rounds):
        stored = store.load(k)
        if stored is None:  # fit the learner on the data so far and estimate the noise on the newest batch
            start = time.perf_counter()
            policy = fit_policy(data, k)
            learner = np.asarray(policy.predict(types.maybe_unwrap_dictobs(held_obs), deterministic=True)[0], dtype=np.float64)
            cov = estimate_noise_covariance(learner, held_labels, noise_scale)
        data = list(demos) if k == 0 else data + newest  # the held-out batch joins the training data
        if stored is None:
            venv = make_venv(int(rng.integers(2**31 - 1)))
            try:
                newest, queries, steps, returns = collect_noisy(expert, cov, venv, episodes_per_round, rng)
            finally:
                venv.close()
            record = dict(
                round=k,
                covariance=cov.tolist(),
                noise_std=np.sqrt(np.diag(cov)).tolist(),
                heldout_action_mse=float(np.mean((learner - held_labels) ** 2)),
                episodes=len(newest),
                steps=steps,
                noisy_returns=returns,
                seconds=time.perf_counter() - start,
            )
            state = dict(record=record, expert_queries=queries, rng_state=rng.bit_generator.state)
            store.save(k, state, newest)
        else:
            state, newest = stored
            rng.bit_generator.state = state["rng_state"]
            result.resumed_rounds.append(k)
        result.expert_queries += state["expert_queries"]
        result.env_steps += state["record"]["steps"]
        result.rounds.append(state["record"])
        held_obs = types.concatenate_maybe_dictobs([t.obs[:-1] for t in newest])
        held_labels = np.concatenate([t.acts for t in newest])
    data = data + newest
    result.policy = fit_policy(data, rounds)
    result.n_transitions = int(sum(len(t.acts) for t in data))
    return result


class DARTLearner(BCLearner):
    """DART (Laskey et al., 2017) on ``imitation``'s BC: noise-injected expert rollouts labelled with clean actions.

    See :func:`benchmarks.methods.dart.run_dart` for the loop. Settings are BC's (each round's fit) plus the ones
    below. The fits of the rounds only serve to estimate the noise, so they train one policy; the final fit trains
    BC's ``n_members``. With :attr:`work_dir` set (the harness sets it) each finished round and each finished member of
    the final fit is kept there, and an interrupted fit resumes from them (``resumed_rounds``, ``resumed_members``
    and ``resumed_seconds`` in its info).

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
        rounds = int(s["rounds"])
        # Gradient steps of each round's BC fit, kept beside the rounds so that a resumed fit still counts them.
        steps_file = None if self.work_dir is None else Path(self.work_dir) / "dart_gradient_steps.json"
        steps: dict[str, int] = json.loads(steps_file.read_text()) if steps_file and steps_file.exists() else {}
        final: dict[str, Any] = {}

        def fit_policy(trajs: Sequence[types.Trajectory], round_index: int) -> BasePolicy:
            last = round_index == rounds
            settings = s if last else dict(s, n_members=1)
            with logger.accumulate_means(f"dart_round_{round_index}"):
                fit = train_bc(
                    trajs,
                    obs_space,
                    act_space,
                    seed + 7919 * round_index,
                    settings,
                    logger,
                    progress_bar,
                    checkpoint_dir=self.work_dir if last else None,  # the rounds are kept whole by run_dart
                )
            steps[str(round_index)] = fit.gradient_steps
            if steps_file is not None:
                steps_file.parent.mkdir(parents=True, exist_ok=True)
                steps_file.write_text(json.dumps(steps))
            if last:
                final.update(resumed_members=fit.resumed, resumed_seconds=fit.resumed_seconds)
            return fit.policy

        def make_venv(venv_seed: int) -> VecEnv:
            venv = DummyVecEnv([lambda: RolloutInfoWrapper(gym.make(env_id, max_episode_steps=s["max_episode_steps"]))])
            venv.seed(venv_seed)
            return venv

        result = run_dart(
            demos,
            expert,
            fit_policy,
            make_venv,
            rounds=rounds,
            episodes_per_round=int(s["episodes_per_round"] or len(demos)),
            noise_scale=float(s["noise_scale"]),
            heldout_fraction=float(s["heldout_fraction"]),
            rng=np.random.default_rng(seed),
            checkpoint_dir=self.work_dir,
            checkpoint_key=dict(s, env_id=env_id, seed=int(seed)),
        )
        self._policy = result.policy
        info = dict(
            env_steps=result.env_steps,
            expert_queries=result.expert_queries,
            gradient_steps=int(sum(steps.values())),
            dart_rounds=result.rounds,
            final_transitions=result.n_transitions,
        )
        resumed_seconds = sum(result.rounds[k]["seconds"] for k in result.resumed_rounds) + final.get("resumed_seconds", 0)
        if result.resumed_rounds or final.get("resumed_members"):
            info.update(
                resumed_rounds=result.resumed_rounds,
                resumed_members=final.get("resumed_members", []),
                resumed_seconds=resumed_seconds,
            )
        return info
