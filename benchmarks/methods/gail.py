"""GAIL with ``imitation``'s trainer, its tuned hyperparameters for the MuJoCo envs, and checkpoints evaluated on
seeds of their own.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import json
import types as pytypes
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar
from unittest import mock

import numpy as np
import torch as th
import tqdm
from imitation.algorithms.adversarial import common as adversarial_common
from imitation.algorithms.adversarial.gail import GAIL
from imitation.data.wrappers import RolloutInfoWrapper
from imitation.rewards.reward_nets import BasicRewardNet, NormalizedRewardNet
from imitation.util import networks
from imitation.util import util as imit_util
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy

from benchmarks.methods.base import Learner
from benchmarks.methods.evaluation import env_spaces, evaluate_returns, n_transitions
from benchmarks.methods.policies import make_policy, policy_kwargs
from benchmarks.seeds import GAIL_CHECKPOINT_EVAL_SEED
from sb3_rmbil.registry import Registry

#: imitation's tuned GAIL hyperparameters for the seals MuJoCo envs (imitation 1.0.1,
#: ``imitation/scripts/config/tuned_hps/gail_seals_<env>_best_hp_eval.json``; seals/Hopper-v1, seals/Walker2d-v1,
#: seals/HalfCheetah-v1). ``rollout_steps`` is imitation's ``rl.batch_size`` (PPO's ``n_steps * n_envs``, over
#: imitation's default 8 envs). The tuned runs use a 64 x 64 policy and 10 M steps; here the policy is 4 x 320 ELU.
GAIL_TUNED: Registry[dict[str, dict[str, Any]]] = Registry(
    "tuned GAIL entry",
    {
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
    },
)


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
            entry, tuned = s["tuned"], copy.deepcopy(GAIL_TUNED.get(s["tuned"]))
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
        """``gail`` (the best checkpoint, chosen with environment returns) and ``gail[<budget>]`` checkpoints.

        For ``"demos"`` the one extra variant is the last checkpoint, so the best-checkpoint selection (the paper's)
        and plain training to the budget are reported side by side. For ``"robustness"``: each of ``robust_budgets``.
        """
        yield self.name, self.policy
        if purpose != "robustness":
            last = self._checkpoints[-1]["label"]
            yield f"{self.name}[{last}]", self._policy_from_state(self._states[last])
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
