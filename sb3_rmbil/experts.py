"""Shipped TRPO experts for the MuJoCo v4 benchmarks, loadable without unpickling.

Each expert is two small files under ``sb3_rmbil/data/experts/``:

* ``<env_id>.pt``: a flat ``dict[str, torch.Tensor]`` (policy weights, Gaussian ``log_std`` and the VecNormalize
  observation mean/variance), read with ``torch.load(..., weights_only=True)``;
* ``<env_id>.json``: metadata (network shape, activation, observation/action spaces, VecNormalize ``clip_obs`` and
  ``epsilon``, and how the expert was trained).

:func:`load` returns an :class:`ExpertPolicy`, an SB3 :class:`~stable_baselines3.common.policies.BasePolicy` that
takes **raw** environment observations (the VecNormalize statistics are folded in) and whose
:meth:`~stable_baselines3.common.policies.BasePolicy.predict` has SB3's signature.

Example::

    import gymnasium as gym
    from sb3_rmbil import experts

    policy = experts.load("Hopper-v4")
    env = gym.make("Hopper-v4")
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs, deterministic=True)
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from torch import nn

EXPERTS_DIR = Path(__file__).resolve().parent / "data" / "experts"
"""Folder holding the shipped expert files."""

FORMAT_VERSION = 1

_ACTIVATIONS: dict[str, type[nn.Module]] = {"Tanh": nn.Tanh, "ReLU": nn.ReLU, "ELU": nn.ELU, "LeakyReLU": nn.LeakyReLU}


def _scan_registry() -> dict[str, Path]:
    """Map each env id with a shipped expert to its ``.pt`` file."""
    if not EXPERTS_DIR.is_dir():
        return {}
    return {p.stem: p for p in sorted(EXPERTS_DIR.glob("*.pt")) if p.with_suffix(".json").is_file()}  # both files required


EXPERTS: dict[str, Path] = _scan_registry()
"""Registry of shipped experts: env id -> weights file (the metadata is the ``.json`` beside it)."""


def shipped_envs() -> list[str]:
    """Env ids that have a shipped expert.

    Returns:
        Sorted list of env ids.
    """
    return sorted(EXPERTS)


def _space_from_json(d: dict[str, Any]) -> gym.spaces.Box:
    return gym.spaces.Box(
        low=np.asarray(d["low"], dtype=d["dtype"]), high=np.asarray(d["high"], dtype=d["dtype"]), dtype=d["dtype"]
    )


def _space_to_json(space: gym.spaces.Box) -> dict[str, Any]:
    # inf bounds are written as JSON's Infinity (Python's json module round-trips them).
    return dict(low=space.low.tolist(), high=space.high.tolist(), dtype=str(space.dtype))


class ExpertPolicy(BasePolicy):
    """Gaussian MLP policy with the VecNormalize observation normalisation folded in.

    Mirrors SB3's ``ActorCriticPolicy`` actor for a ``Box`` action space: ``obs -> normalise -> policy_net ->
    action_net`` gives the Gaussian mean, ``exp(log_std)`` its (state-independent) standard deviation.

    Args:
        observation_space: Raw observation space of the environment.
        action_space: Action space of the environment.
        net_arch: Hidden layer sizes of the policy network.
        activation: Name of the activation (``"Tanh"``, ``"ReLU"``, ...).
        clip_obs: VecNormalize's ``clip_obs``.
        epsilon: VecNormalize's ``epsilon``.
        generator: Optional torch generator used by ``predict(..., deterministic=False)``; see
            :meth:`set_generator`.
    """

    def __init__(
        self,
        observation_space: gym.spaces.Box,
        action_space: gym.spaces.Box,
        net_arch: list[int],
        activation: str = "Tanh",
        clip_obs: float = 10.0,
        epsilon: float = 1e-8,
        generator: th.Generator | None = None,
    ) -> None:
        super().__init__(observation_space, action_space, squash_output=False)
        self.net_arch = list(net_arch)
        self.activation = activation
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        obs_dim = int(np.prod(observation_space.shape))
        act_dim = int(np.prod(action_space.shape))
        layers: list[nn.Module] = []
        last = obs_dim
        for size in self.net_arch:
            layers += [nn.Linear(last, size), _ACTIVATIONS[activation]()]
            last = size
        self.policy_net = nn.Sequential(*layers)
        self.action_net = nn.Linear(last, act_dim)
        self.log_std = nn.Parameter(th.zeros(act_dim))
        # float64 like VecNormalize's RunningMeanStd, so normalisation matches SB3's pipeline bit for bit.
        self.register_buffer("obs_mean", th.zeros(obs_dim, dtype=th.float64))
        self.register_buffer("obs_var", th.ones(obs_dim, dtype=th.float64))
        self.generator = generator

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(net_arch=self.net_arch, activation=self.activation, clip_obs=self.clip_obs, epsilon=self.epsilon)
        return data

    def set_generator(self, generator: th.Generator | None) -> None:
        """Use ``generator`` for the Gaussian noise of ``predict(..., deterministic=False)``.

        Args:
            generator: A CPU ``torch.Generator`` (``None``: torch's global generator).
        """
        self.generator = generator

    def normalize_obs(self, obs: th.Tensor) -> th.Tensor:
        """Apply VecNormalize's observation normalisation.

        Args:
            obs: Raw observations, shape ``(batch, obs_dim)``.

        Returns:
            Normalised float32 observations.
        """
        obs = obs.to(th.float64).reshape(obs.shape[0], -1)
        normed = (obs - self.obs_mean) / th.sqrt(self.obs_var + self.epsilon)
        return th.clamp(normed, -self.clip_obs, self.clip_obs).float()

    def mean_and_std(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Gaussian parameters of the (pre-clipping) action distribution.

        Args:
            obs: Raw observations, shape ``(batch, obs_dim)``.

        Returns:
            ``(mean, std)``, each of shape ``(batch, act_dim)``.
        """
        mean = self.action_net(self.policy_net(self.normalize_obs(obs)))
        return mean, th.exp(self.log_std).expand_as(mean)

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """Unclipped actions for raw observations (see :meth:`_predict`)."""
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        mean, std = self.mean_and_std(observation)
        if deterministic:
            return mean
        noise = th.randn(mean.shape, generator=self.generator, dtype=mean.dtype, device=mean.device)
        return mean + std * noise

    def distribution_params(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Numpy version of :meth:`mean_and_std` for one or a batch of raw observations.

        Args:
            observation: Raw observation(s), shape ``(obs_dim,)`` or ``(batch, obs_dim)``.

        Returns:
            ``(mean, std)`` with the batch dimension of ``observation`` (dropped for a single observation).
        """
        obs = np.asarray(observation)
        single = obs.ndim == len(self.observation_space.shape)
        with th.no_grad():
            mean, std = self.mean_and_std(th.as_tensor(obs.reshape(-1, *self.observation_space.shape)))
        mean_np, std_np = mean.numpy(), std.numpy()
        return (mean_np[0], std_np[0]) if single else (mean_np, std_np)

    def sample(self, observation: np.ndarray, rng: np.random.Generator | th.Generator, clip: bool = True) -> np.ndarray:
        """Sample actions from the expert's Gaussian with an explicit random generator.

        Args:
            observation: Raw observation(s), shape ``(obs_dim,)`` or ``(batch, obs_dim)``.
            rng: ``np.random.Generator`` (noise drawn with ``standard_normal`` in float32) or ``torch.Generator``.
            clip: Clip to the action space, as SB3's ``predict`` does (the clipped action is the one executed).

        Returns:
            Actions with the batch dimension of ``observation``.
        """
        mean, std = self.distribution_params(observation)
        if isinstance(rng, np.random.Generator):
            noise = rng.standard_normal(mean.shape, dtype=np.float32)
        else:
            noise = th.randn(mean.shape, generator=rng, dtype=th.float32).numpy()
        action = mean + std * noise
        if clip:
            action = np.clip(action, self.action_space.low, self.action_space.high)
        return action


def _paths(env_id: str) -> tuple[Path, Path]:
    weights = EXPERTS.get(env_id)
    if weights is None:
        raise ValueError(f"No shipped expert for {env_id!r}; shipped experts: {shipped_envs()}")
    return weights, weights.with_suffix(".json")


def metadata(env_id: str) -> dict[str, Any]:
    """Metadata of a shipped expert (architecture, spaces, training run info).

    Args:
        env_id: Gymnasium id, e.g. ``"Hopper-v4"``.

    Returns:
        The parsed JSON metadata.

    Raises:
        ValueError: If no expert is shipped for ``env_id``.
    """
    _, meta_path = _paths(env_id)
    with open(meta_path) as f:
        return json.load(f)


def load_from_files(weights_path: str | os.PathLike, metadata_path: str | os.PathLike) -> ExpertPolicy:
    """Build an :class:`ExpertPolicy` from a weights file and its JSON metadata.

    The weights are read with ``torch.load(..., weights_only=True)``: a file holding arbitrary pickled objects is
    rejected (``pickle.UnpicklingError``) instead of being executed.

    Args:
        weights_path: ``.pt`` file with a flat ``dict[str, Tensor]``.
        metadata_path: The matching ``.json``.

    Returns:
        The policy, in evaluation mode, on CPU.
    """
    with open(metadata_path) as f:
        meta = json.load(f)
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"Unsupported expert format {meta.get('format_version')!r} in {metadata_path}")
    state_dict = th.load(weights_path, map_location="cpu", weights_only=True)
    if not isinstance(state_dict, dict) or not all(isinstance(v, th.Tensor) for v in state_dict.values()):
        raise ValueError(f"{weights_path} is not a flat dict of tensors")
    policy = ExpertPolicy(
        _space_from_json(meta["observation_space"]),
        _space_from_json(meta["action_space"]),
        net_arch=meta["net_arch"],
        activation=meta["activation"],
        clip_obs=meta["clip_obs"],
        epsilon=meta["epsilon"],
    )
    policy.load_state_dict(state_dict, strict=True)
    policy.set_training_mode(False)
    return policy


def load(env_id: str, generator: th.Generator | None = None) -> ExpertPolicy:
    """Load the shipped expert for ``env_id``.

    Args:
        env_id: Gymnasium id, one of :data:`EXPERTS`.
        generator: Optional torch generator for ``predict(..., deterministic=False)``.

    Returns:
        An :class:`ExpertPolicy` taking raw observations.

    Raises:
        ValueError: If no expert is shipped for ``env_id``.
    """
    weights, meta = _paths(env_id)
    policy = load_from_files(weights, meta)
    policy.set_generator(generator)
    return policy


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
        observation_space=_space_to_json(obs_space),
        action_space=_space_to_json(act_space),
        source_model=os.path.basename(str(model_path)),
        algo=type(model).__name__,
        training=extra_metadata or {},
    )
    with open(weights_path.with_suffix(".json"), "w") as f:
        json.dump(meta, f, indent=2)
    EXPERTS[env_id] = weights_path
    return weights_path
