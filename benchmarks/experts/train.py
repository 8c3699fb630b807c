"""Train a TRPO expert for a MuJoCo v4 task with rl-baselines3-zoo's tuned TRPO settings.

Example::

    python -m benchmarks.experts.train --env Hopper-v4 --steps 1000000 --seed 0 --out /work/expert_runs/Hopper-v4

The run folder receives ``final_model.zip`` / ``final_vecnormalize.pkl``, the best checkpoint found by periodic
deterministic evaluation (``best_model.zip`` / ``best_vecnormalize.pkl``), ``evaluations.npz`` and ``run_info.json``
(steps, wall-clock, hyperparameters). ``--export`` then turns a checkpoint into the pickle-free files shipped under
``sb3_rmbil/data/experts/`` (see :mod:`sb3_rmbil.experts`).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import numpy as np
import torch as th
from sb3_contrib import TRPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

# rl-baselines3-zoo hyperparams/trpo.yml (MuJoCo "mujoco-defaults", which inherit the tuned pybullet defaults).
ZOO_TRPO: dict[str, Any] = dict(
    n_steps=1024,
    batch_size=128,
    gamma=0.99,
    gae_lambda=0.95,
    sub_sampling_factor=1,
    cg_max_steps=25,
    cg_damping=0.1,
    n_critic_updates=20,
    learning_rate=1e-3,
)
ZOO_N_ENVS = 2
# Per-env overrides from the zoo file.
ZOO_OVERRIDES: dict[str, dict[str, Any]] = {"HalfCheetah-v4": dict(target_kl=0.04)}


class SaveVecNormalizeCallback(BaseCallback):
    """Save the training VecNormalize statistics whenever EvalCallback finds a new best model.

    Args:
        path: Destination ``.pkl`` file.
    """

    def __init__(self, path: str) -> None:
        super().__init__()
        self.path = path

    def _on_step(self) -> bool:
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            vec_normalize.save(self.path)
        return True


def hyperparams(env_id: str) -> dict[str, Any]:
    """TRPO keyword arguments for ``env_id`` (zoo defaults plus per-env overrides).

    Args:
        env_id: Gymnasium id, e.g. ``"Hopper-v4"``.

    Returns:
        Keyword arguments for :class:`sb3_contrib.TRPO`.
    """
    return {**ZOO_TRPO, **ZOO_OVERRIDES.get(env_id, {})}


def train(env_id: str, steps: int, seed: int, out: str, eval_freq: int, n_eval_episodes: int, threads: int) -> None:
    """Train TRPO on ``env_id`` and write checkpoints, evaluations and ``run_info.json`` to ``out``.

    Args:
        env_id: Gymnasium id.
        steps: Total environment steps.
        seed: Random seed.
        out: Run folder.
        eval_freq: Evaluate (deterministic) every this many total environment steps.
        n_eval_episodes: Episodes per evaluation.
        threads: ``torch.set_num_threads`` value.
    """
    os.makedirs(out, exist_ok=True)
    th.set_num_threads(threads)
    env = VecNormalize(make_vec_env(env_id, n_envs=ZOO_N_ENVS, seed=seed), norm_obs=True, norm_reward=True, gamma=0.99)
    eval_env = VecNormalize(make_vec_env(env_id, n_envs=1, seed=seed + 10_000), training=False, norm_reward=False)
    kwargs = hyperparams(env_id)
    model = TRPO("MlpPolicy", env, seed=seed, verbose=0, **kwargs)
    per_env_freq = max(eval_freq // ZOO_N_ENVS, 1)
    eval_cb = EvalCallback(
        eval_env,
        n_eval_episodes=n_eval_episodes,
        eval_freq=per_env_freq,
        log_path=out,
        best_model_save_path=out,
        deterministic=True,
        callback_on_new_best=SaveVecNormalizeCallback(os.path.join(out, "best_vecnormalize.pkl")),
        verbose=1,
    )
    ckpt_cb = CheckpointCallback(save_freq=per_env_freq * 4, save_path=os.path.join(out, "ckpt"), save_vecnormalize=True)
    start = time.time()
    model.learn(total_timesteps=steps, callback=CallbackList([eval_cb, ckpt_cb]))
    wall = time.time() - start
    model.save(os.path.join(out, "final_model"))
    env.save(os.path.join(out, "final_vecnormalize.pkl"))
    evals = np.load(os.path.join(out, "evaluations.npz"))
    best_idx = int(np.argmax(evals["results"].mean(axis=1)))
    info = dict(
        env_id=env_id,
        algo="TRPO (sb3-contrib)",
        n_envs=ZOO_N_ENVS,
        normalize=dict(norm_obs=True, norm_reward=True),
        hyperparams=kwargs,
        seed=seed,
        total_timesteps=int(model.num_timesteps),
        wall_clock_s=wall,
        best_eval_timestep=int(evals["timesteps"][best_idx]),
        best_eval_mean=float(evals["results"][best_idx].mean()),
        torch_threads=threads,
    )
    with open(os.path.join(out, "run_info.json"), "w") as f:
        json.dump(info, f, indent=2)
    print(json.dumps(info, indent=2))


def rank_checkpoints(env_id: str, run_dir: str, n_episodes: int) -> list[dict[str, Any]]:
    """Evaluate every checkpoint of a run with its deterministic and its stochastic (Gaussian) policy.

    The stochastic success rate (share of episodes reaching the 1000-step limit) matters for the stochastic demos:
    a checkpoint whose own Gaussian keeps falling leaves few accepted seeds. Writes ``<run_dir>/checkpoints.json``.

    Args:
        env_id: Gymnasium id.
        run_dir: Run folder written by :func:`train`.
        n_episodes: Episodes per checkpoint and mode (seeds ``0..n_episodes-1``).

    Returns:
        One dict per checkpoint (model/vecnormalize paths, timestep, deterministic/stochastic mean return,
        stochastic full-length rate).
    """
    import re
    import tempfile

    import gymnasium as gym

    from benchmarks.experts.export import export_sb3_model
    from benchmarks.experts.make_demos import rollout_episode
    from sb3_rmbil.experts import load_from_files

    th.set_num_threads(1)
    candidates = [(os.path.join(run_dir, "best_model.zip"), os.path.join(run_dir, "best_vecnormalize.pkl"), None)]
    ckpt_dir = os.path.join(run_dir, "ckpt")
    for name in sorted(os.listdir(ckpt_dir)) if os.path.isdir(ckpt_dir) else []:
        m = re.fullmatch(r"rl_model_(\d+)_steps\.zip", name)
        if m:
            vn = os.path.join(ckpt_dir, f"rl_model_vecnormalize_{m.group(1)}_steps.pkl")
            candidates.append((os.path.join(ckpt_dir, name), vn, int(m.group(1))))
    env = gym.make(env_id)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for model_path, vn_path, step in candidates:
            weights = export_sb3_model(env_id, model_path, vn_path, out_dir=tmp)
            policy = load_from_files(weights, weights.with_suffix(".json"))
            row: dict[str, Any] = dict(model=model_path, vecnormalize=vn_path, timestep=step)
            for kind in ("deterministic", "stochastic"):
                results = [rollout_episode(env, policy, seed, kind) for seed in range(n_episodes)]
                row[f"{kind}_mean_return"] = float(np.mean([r[2].astype(np.float64).sum() for r in results]))
                row[f"{kind}_full_rate"] = float(np.mean([r[3] for r in results]))
            print(json.dumps(row))
            rows.append(row)
    with open(os.path.join(run_dir, "checkpoints.json"), "w") as f:
        json.dump(rows, f, indent=2)
    return rows


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True)
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="run folder (default /work/expert_runs/<env>)")
    parser.add_argument("--eval-freq", type=int, default=50_000)
    parser.add_argument("--n-eval-episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--export",
        default=None,
        metavar="MODEL_ZIP",
        help="instead of training, export MODEL_ZIP (+ VecNormalize pkl given by --vecnormalize) to sb3_rmbil/data/experts",
    )
    parser.add_argument("--vecnormalize", default=None)
    parser.add_argument("--exported-timestep", type=int, default=None, help="training step of the exported checkpoint")
    parser.add_argument("--selection-note", default=None, help="why this checkpoint was exported (stored in metadata)")
    parser.add_argument("--rank-checkpoints", action="store_true", help="evaluate all checkpoints of --out (det + stoch)")
    parser.add_argument("--run-info", default=None, help="run_info.json whose fields are copied into the shipped metadata")
    args = parser.parse_args(argv)
    if args.export is not None:
        from benchmarks.experts.export import export_sb3_model

        extra = {}
        if args.run_info is not None:
            with open(args.run_info) as f:
                extra = json.load(f)
        if args.exported_timestep is not None:
            extra["exported_timestep"] = args.exported_timestep
        if args.selection_note is not None:
            extra["selection_note"] = args.selection_note
        path = export_sb3_model(args.env, args.export, args.vecnormalize, extra_metadata=extra)
        print(f"exported to {path}")
        return
    out = args.out or os.path.join("/work/expert_runs", args.env)
    if args.rank_checkpoints:
        rank_checkpoints(args.env, out, args.n_eval_episodes)
        return
    train(args.env, args.steps, args.seed, out, args.eval_freq, args.n_eval_episodes, args.threads)


if __name__ == "__main__":
    main()
