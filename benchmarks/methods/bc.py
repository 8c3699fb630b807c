"""Behavioural cloning with ``imitation``'s ``bc.BC`` on the 4 x 320 ELU policy."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch as th
from imitation.algorithms import bc
from imitation.data import rollout, types
from imitation.util import logger as imit_logger
from stable_baselines3.common.policies import ActorCriticPolicy

from benchmarks.methods.base import Learner
from benchmarks.methods.evaluation import env_spaces
from benchmarks.methods.policies import load_policy_state, make_policy, save_policy_state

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
