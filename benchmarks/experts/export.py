"""Export of a trained SB3 on-policy model (+ VecNormalize statistics) to the shipped, pickle-free expert format.

The inverse is :func:`sb3_rmbil.experts.load`. This reads trusted, locally produced SB3 files (VecNormalize's ``.pkl``
is a pickle), and needs sb3-contrib for TRPO: it is benchmark tooling, not part of the library.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from torch import nn

from sb3_rmbil.experts import EXPERTS, EXPERTS_DIR, FORMAT_VERSION, ExpertPolicy
from sb3_rmbil.save_util import box_to_json


def export_sb3_model(
    env_id: str,
    model_path: str | os.PathLike,
    vecnormalize_path: str | os.PathLike | None,
    out_dir: str | os.PathLike = EXPERTS_DIR,
    extra_metadata: dict[str, Any] | None = None,
) -> Path:
    """Convert a trained SB3 on-policy model (+ VecNormalize statistics) into the pickle-free shipped format.

    This reads *trusted, locally produced* SB3 files (the VecNormalize ``.pkl`` is a pickle); only use it on
    checkpoints you created.

    Args:
        env_id: Gymnasium id the model was trained on.
        model_path: SB3 ``.zip`` of a model with an ``ActorCriticPolicy`` (TRPO, PPO, A2C) and a Box action space.
        vecnormalize_path: VecNormalize ``.pkl`` (``None``: no observation normalisation).
        out_dir: Destination folder.
        extra_metadata: Extra JSON-serialisable fields (training run info) stored under ``"training"``.

    Returns:
        Path of the written ``.pt`` file.
    """
    from sb3_contrib import TRPO
    from stable_baselines3 import A2C, PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    model = None
    for cls in (TRPO, PPO, A2C):
        try:
            model = cls.load(model_path, device="cpu")
            break
        except Exception:  # noqa: BLE001 - try the next algorithm class
            continue
    if model is None:
        raise ValueError(f"Could not load {model_path} as TRPO/PPO/A2C")
    sb3_policy = model.policy
    env = gym.make(env_id)
    obs_space, act_space = env.observation_space, env.action_space
    env.close()
    pi_layers = [m for m in sb3_policy.mlp_extractor.policy_net if isinstance(m, nn.Linear)]
    activations = [type(m).__name__ for m in sb3_policy.mlp_extractor.policy_net if not isinstance(m, nn.Linear)]
    net_arch = [m.out_features for m in pi_layers]
    clip_obs, epsilon = 10.0, 1e-8
    mean = np.zeros(obs_space.shape, dtype=np.float64)
    var = np.ones(obs_space.shape, dtype=np.float64)
    if vecnormalize_path is not None:
        vec_norm = VecNormalize.load(str(vecnormalize_path), make_vec_env(env_id, n_envs=1))
        assert vec_norm.norm_obs
        clip_obs, epsilon = float(vec_norm.clip_obs), float(vec_norm.epsilon)
        mean, var = vec_norm.obs_rms.mean.astype(np.float64), vec_norm.obs_rms.var.astype(np.float64)
    policy = ExpertPolicy(obs_space, act_space, net_arch, activations[0] if activations else "Tanh", clip_obs, epsilon)
    state = {f"policy_net.{k}": v for k, v in sb3_policy.mlp_extractor.policy_net.state_dict().items()}
    state.update({f"action_net.{k}": v for k, v in sb3_policy.action_net.state_dict().items()})
    state["log_std"] = sb3_policy.log_std.detach()
    state["obs_mean"] = th.as_tensor(mean)
    state["obs_var"] = th.as_tensor(var)
    policy.load_state_dict(state, strict=True)
    # Sanity check: same mean action as the SB3 model fed VecNormalize-normalised observations.
    probe = np.stack([obs_space.sample() * 0.1 for _ in range(8)]).astype(np.float64)
    normed = np.clip((probe - mean) / np.sqrt(var + epsilon), -clip_obs, clip_obs)
    ref, _ = model.predict(normed, deterministic=True)
    ours, _ = policy.predict(probe, deterministic=True)
    if not np.allclose(ref, ours, atol=1e-5):
        raise RuntimeError("exported policy does not reproduce the SB3 model")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    weights_path = out_dir / f"{env_id}.pt"
    th.save({k: v.detach().clone().contiguous() for k, v in policy.state_dict().items()}, weights_path)
    meta = dict(
        format_version=FORMAT_VERSION,
        env_id=env_id,
        net_arch=net_arch,
        activation=policy.activation,
        clip_obs=clip_obs,
        epsilon=epsilon,
        observation_space=box_to_json(obs_space),
        action_space=box_to_json(act_space),
        source_model=os.path.basename(str(model_path)),
        algo=type(model).__name__,
        training=extra_metadata or {},
    )
    with open(weights_path.with_suffix(".json"), "w") as f:
        json.dump(meta, f, indent=2)
    EXPERTS[env_id] = weights_path
    return weights_path
