"""Diagnostics of a fit: does the model know what an action does, and does the controller act like the expert?

Four measurements, all on held-out demonstrations (none needs training interaction):

* :func:`implied_action_error`: the controller's action on the expert's own states, tracking the expert's next state,
  against the expert's action (normalized MSE). Proposition 3.1 says it should be small when the model is right.
* :func:`open_loop_error`: the Neural ODE's open-loop state error after 1, 10, 50 ... steps under the demonstrated
  actions (normalized MSE), from every window start.
* :func:`input_sensitivity`: how well the learned ``df/du`` predicts the change of the next state when the action is
  perturbed, as an R^2 against MuJoCo's answer. This needs the env (to set states and step them), so it is an
  evaluation-time check; it is the measurement behind ``NOTES.md``'s finding that expert-only deterministic data
  leaves the action's effect unidentified (R^2 0.31 against 0.88 on stochastic demonstrations).

* :func:`model_rollout`: the inference policy rolled out inside the learned Neural ODE from held-out starts, and how
  far it leaves the demonstrations (an offline check of a whole fit). On Hopper's failing seeds it did not predict
  the true return (``docs/results.md``, "Why an RMBIL seed fails"), so nothing uses it to reject a fit.

:func:`diagnose` runs the first three and records them under ``rmbil/diagnostics/...``. This module reads a fitted model;
the trainer does not import it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
import torch
from imitation.data import types

from sb3_rmbil.controller import closed_loop_rollout, implied_action_mse
from sb3_rmbil.dataset import validate_demonstrations

if TYPE_CHECKING:  # pragma: no cover
    from sb3_rmbil.rmbil import RMBIL


def _normalized(model: RMBIL, trajs: Sequence[types.Trajectory]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    with torch.no_grad():
        states = [model.obs_normalizer(torch.as_tensor(np.asarray(t.obs, np.float32), device=model.device)) for t in trajs]
        actions = [model.act_normalizer(torch.as_tensor(np.asarray(t.acts, np.float32), device=model.device)) for t in trajs]
    return states, actions


@torch.no_grad()
def implied_action_error(model: RMBIL, trajs: Sequence[types.Trajectory]) -> float:
    """Normalized MSE between ``pi_phi(K_n (x_{t+1} - x_t), x_t)`` (training gain) and the expert's ``u_t``."""
    states, actions = _normalized(model, trajs)
    x, x_next, u = torch.cat([s[:-1] for s in states]), torch.cat([s[1:] for s in states]), torch.cat(actions)
    return implied_action_mse(model.controller, x, x_next, u, model.config.gain).item()


@torch.no_grad()
def open_loop_error(
    model: RMBIL, trajs: Sequence[types.Trajectory], steps: Sequence[int] = (1, 10, 50), max_starts: int = 512
) -> dict[int, float]:
    """Normalized state MSE after each of ``steps`` open-loop steps, averaged over up to ``max_starts`` starts."""
    states, actions = _normalized(model, trajs)
    horizon = max(steps)
    starts = [(k, i) for k, s in enumerate(states) for i in range(0, len(s) - horizon - 1, max(1, horizon // 2))]
    if not starts:
        raise ValueError(f"open_loop_error needs trajectories longer than {horizon} steps.")
    pick = np.random.default_rng(0).permutation(len(starts))[:max_starts]
    x0 = torch.stack([states[starts[j][0]][starts[j][1]] for j in pick])
    u = torch.stack([actions[starts[j][0]][starts[j][1] : starts[j][1] + horizon] for j in pick])
    true = torch.stack([states[starts[j][0]][starts[j][1] : starts[j][1] + horizon + 1] for j in pick])
    pred = model.dynamics.rollout(x0, u, model.sample_period)
    return {s: torch.mean((pred[:, s] - true[:, s]) ** 2).item() for s in steps}


def _set_state_from_obs(env: gym.Env, obs: np.ndarray) -> None:
    """Sets a MuJoCo locomotion env (obs = qpos[1:], qvel) to ``obs``, with the x position at 0."""
    unwrapped = env.unwrapped
    nq, nv = unwrapped.model.nq, unwrapped.model.nv
    if obs.shape[0] != nq - 1 + nv:
        name = env.spec.id if env.spec else type(unwrapped).__name__
        raise ValueError(
            f"input_sensitivity needs observations (qpos[1:], qvel) of a MuJoCo locomotion env; {name} "
            f"has nq={nq}, nv={nv} but observations of size {obs.shape[0]}."
        )
    unwrapped.set_state(np.concatenate([[0.0], obs[: nq - 1]]), obs[nq - 1 :])


@torch.no_grad()
def input_sensitivity(
    model: RMBIL,
    env: gym.Env,
    trajs: Sequence[types.Trajectory],
    n_states: int = 400,
    action_noise: float = 0.3,
    seed: int = 0,
) -> dict[str, float]:
    """R^2 and mean cosine of the model's predicted effect of an action perturbation against MuJoCo's.

    For demonstration states ``x`` with actions ``u``, and ``u' = clip(u + N(0, action_noise^2))``, compares the
    model's ``x_hat(x, u') - x_hat(x, u)`` with the env's ``x(x, u') - x(x, u)``, in normalized units.

    Args:
        model: A fitted RMBIL.
        env: The env the demonstrations came from (a MuJoCo locomotion env: Hopper, Walker2d, HalfCheetah).
        trajs: Held-out demonstrations.
        n_states: Number of demonstration states to test.
        action_noise: Standard deviation of the action perturbation (raw units).
        seed: Seed of the state choice and the perturbations.

    Returns:
        ``{"r2", "cosine", "true_effect_rms", "one_step_rms"}``.
    """
    rng = np.random.default_rng(seed)
    obs = np.concatenate([np.asarray(t.obs[:-1], np.float64) for t in trajs])
    acts = np.concatenate([np.asarray(t.acts, np.float64) for t in trajs])
    pick = rng.choice(len(obs), size=min(n_states, len(obs)), replace=False)
    low, high = env.action_space.low, env.action_space.high
    env.reset(seed=seed)
    true_next = {"u": [], "v": []}
    perturbed = np.clip(acts[pick] + action_noise * rng.standard_normal(acts[pick].shape), low, high)
    for j, i in enumerate(pick):
        for key, action in (("u", acts[i]), ("v", perturbed[j])):
            _set_state_from_obs(env, obs[i])
            true_next[key].append(env.unwrapped.step(action)[0])
    norm = model.obs_normalizer
    x = norm(torch.as_tensor(obs[pick], dtype=torch.float32))
    true_u = norm(torch.as_tensor(np.array(true_next["u"]), dtype=torch.float32))
    true_v = norm(torch.as_tensor(np.array(true_next["v"]), dtype=torch.float32))
    pred_u = model.dynamics.step(
        x, model.act_normalizer(torch.as_tensor(acts[pick], dtype=torch.float32)), model.sample_period
    )
    pred_v = model.dynamics.step(x, model.act_normalizer(torch.as_tensor(perturbed, dtype=torch.float32)), model.sample_period)
    d_true, d_pred = true_v - true_u, pred_v - pred_u
    r2 = 1.0 - torch.sum((d_pred - d_true) ** 2) / torch.sum(d_true**2)
    cosine = torch.nn.functional.cosine_similarity(d_pred, d_true, dim=-1).mean()
    return {
        "r2": r2.item(),
        "cosine": cosine.item(),
        "true_effect_rms": torch.sqrt(torch.mean(d_true**2)).item(),
        "one_step_rms": torch.sqrt(torch.mean((pred_u - true_u) ** 2)).item(),
    }


def diagnose(
    model: RMBIL,
    trajectories: Sequence[types.Trajectory],
    env: gym.Env | None = None,
    open_loop_steps: Sequence[int] = (1, 10, 50),
) -> dict[str, float]:
    """Measures a fit on held-out demonstrations and records it under ``rmbil/diagnostics/...`` of its logger.

    Args:
        model: A fitted RMBIL.
        trajectories: Held-out demonstrations (not the training ones, for an honest figure).
        env: The env they came from; enables the input-sensitivity check (it sets MuJoCo states, and is not
            training interaction).
        open_loop_steps: Steps at which the open-loop state error is reported.

    Returns:
        The measurements: implied action MSE, open-loop MSE per step, and with ``env`` the input-sensitivity
        R^2 and cosine.

    Raises:
        ValueError: For demonstrations shorter than ``max(open_loop_steps) + 1`` steps or of other spaces.
    """
    trajs, _, _ = validate_demonstrations(trajectories, max(open_loop_steps) + 1, model.observation_space, model.action_space)
    out = {"implied_action_mse": implied_action_error(model, trajs)}
    for step, err in open_loop_error(model, trajs, open_loop_steps).items():
        out[f"open_loop_mse_{step}"] = err
    if env is not None:
        for key, value in input_sensitivity(model, env, trajs).items():
            out[f"input_sensitivity_{key}"] = value
    model.log_metrics({f"rmbil/diagnostics/{key}": value for key, value in out.items()})
    return out


@torch.no_grad()
def model_rollout(
    model: RMBIL,
    trajectories: Sequence[types.Trajectory],
    steps: int = 200,
    support: Sequence[types.Trajectory] | None = None,
    max_starts: int = 64,
) -> dict[str, float]:
    """Rolls the inference policy out inside the learned Neural ODE and measures how far it leaves the demonstrations.

    From the first state of each trajectory, the policy acts as it would on the robot (decoder reference, controller
    at the policy's gain, actions clipped to the action space) and the Neural ODE integrates one sample period per
    step. No environment is touched: this is an offline check of a whole fit. It reports, in normalized state units,
    the distance from each predicted state to the nearest demonstrated state (``support``: by default the
    trajectories themselves), and the error against the trajectory's own states in the first steps.

    Args:
        model: A fitted RMBIL.
        trajectories: Held-out demonstrations whose first states start the rollouts.
        steps: Steps per rollout.
        support: Demonstrations whose states count as "on the data" (e.g. the training ones).
        max_starts: At most this many rollouts.

    Returns:
        ``{"support_distance_mean", "support_distance_final", "steps_on_support", "time_indexed_mse_10"}``:
        mean and last-step nearest-demonstration distance, the mean number of steps before the distance first exceeds
        1 (one standard deviation of the data), and the state MSE against the trajectory over the first 10 steps.
    """
    norm = model.obs_normalizer
    states = [norm(torch.as_tensor(np.asarray(t.obs, np.float32), device=model.device)) for t in trajectories]
    cloud = torch.cat(
        [norm(torch.as_tensor(np.asarray(t.obs, np.float32), device=model.device)) for t in (support or trajectories)]
    )
    x = torch.stack([s[0] for s in states[:max_starts]])
    gain = torch.as_tensor(np.asarray(model.policy.gain, np.float32), device=model.device)
    rollout, _ = closed_loop_rollout(  # (starts, steps, state_dim)
        model.dynamics,
        model.controller,
        x,
        model.generator.reference,  # deterministic (z = 0) by default
        gain,
        model.sample_period,
        action_bounds=model.normalized_action_bounds(),
        steps=steps,
    )
    distance = torch.cdist(rollout.reshape(-1, rollout.shape[-1]), cloud).min(dim=1).values.reshape(rollout.shape[:2])
    off = distance > 1.0
    first_off = torch.where(off.any(dim=1), off.float().argmax(dim=1), torch.full_like(off[:, 0], steps, dtype=torch.long))
    k = min(10, steps, *(len(s) - 1 for s in states[: len(rollout)]))
    truth = torch.stack([s[1 : k + 1] for s in states[: len(rollout)]])
    return {
        "support_distance_mean": distance.mean().item(),
        "support_distance_final": distance[:, -1].mean().item(),
        "steps_on_support": first_off.float().mean().item(),
        "time_indexed_mse_10": torch.mean((rollout[:, :k] - truth) ** 2).item(),
    }
