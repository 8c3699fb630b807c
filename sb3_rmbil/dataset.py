"""Demonstrations at the door: validation of imitation ``Trajectory`` objects, inferred spaces, training windows.

Everything a user can get wrong about the data is checked here, once, with a message that says what to change; and
:func:`action_excitation` measures, from the data alone, whether the demonstrations can tell what an action does.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces
from imitation.data import types


def check_box(space: spaces.Space, name: str) -> spaces.Box:
    """Returns ``space`` if it is a 1-D ``Box``; raises ``TypeError`` naming the fix otherwise."""
    if not isinstance(space, spaces.Box):
        raise TypeError(
            f"RMBIL needs a gymnasium.spaces.Box {name}, got {type(space).__name__}. "
            "Flatten Dict/Tuple observations (gymnasium.wrappers.FlattenObservation) and use continuous actions."
        )
    if len(space.shape) != 1:
        raise TypeError(f"RMBIL needs a 1-D Box {name}, got shape {space.shape}; flatten it first.")
    return space


def validate_demonstrations(
    demonstrations: Sequence[types.Trajectory],
    horizon: int,
    observation_space: spaces.Space | None = None,
    action_space: spaces.Space | None = None,
) -> tuple[list[types.Trajectory], spaces.Box, spaces.Box]:
    """Checks the demonstrations and infers the spaces left out.

    Args:
        demonstrations: A non-empty sequence of :class:`imitation.data.types.Trajectory`.
        horizon: The prediction horizon ``tau``; each trajectory needs at least ``tau`` transitions (``tau + 1``
            states).
        observation_space: Expected observation space, or None to infer ``Box(-inf, inf, (obs_dim,))``.
        action_space: Expected action space, or None to infer a ``Box`` spanning the demonstrated actions.

    Returns:
        ``(trajectories, observation_space, action_space)``.

    Raises:
        TypeError: For data that is not a sequence of trajectories, dict observations, or non-Box spaces.
        ValueError: For empty data, too-short trajectories, shape mismatches, or non-finite values.
    """
    if isinstance(demonstrations, types.Trajectory):
        raise TypeError("Pass a sequence of Trajectory objects (e.g. [traj]), not a single Trajectory.")
    if isinstance(demonstrations, types.TransitionsMinimal) or not isinstance(demonstrations, Sequence):
        raise TypeError(
            "RMBIL learns from whole trajectories: pass a sequence of imitation.data.types.Trajectory, "
            f"got {type(demonstrations).__name__}. Flattened Transitions lose the time order the Neural ODE needs."
        )
    trajs = list(demonstrations)
    if not trajs:
        raise ValueError("No demonstrations given: pass at least one Trajectory.")
    for k, traj in enumerate(trajs):
        if not isinstance(traj, types.Trajectory):
            raise TypeError(f"Demonstration {k} is a {type(traj).__name__}, not an imitation.data.types.Trajectory.")
        if isinstance(traj.obs, types.DictObs):
            raise TypeError("Dict observations are not supported; flatten them (gymnasium.wrappers.FlattenObservation).")
    if observation_space is not None:
        check_box(observation_space, "observation space")
    if action_space is not None:
        check_box(action_space, "action space")
    elif np.issubdtype(np.asarray(trajs[0].acts).dtype, np.integer):
        raise TypeError(
            "The demonstrated actions are integers: discrete actions are not supported. RMBIL needs continuous "
            "(Box) actions, whose effect a Neural ODE can model."
        )

    obs_dim = (
        observation_space.shape[0]
        if observation_space is not None
        else np.asarray(trajs[0].obs).reshape(len(trajs[0].obs), -1).shape[1]
    )
    act_dim = (
        action_space.shape[0]
        if action_space is not None
        else np.asarray(trajs[0].acts).reshape(len(trajs[0].acts), -1).shape[1]
    )
    for k, traj in enumerate(trajs):
        obs, acts = np.asarray(traj.obs), np.asarray(traj.acts)
        if obs.ndim != 2 or obs.shape[1] != obs_dim:
            raise ValueError(f"Demonstration {k}: observations have shape {obs.shape}, expected (T + 1, {obs_dim}).")
        if acts.ndim != 2 or acts.shape[1] != act_dim:
            raise ValueError(f"Demonstration {k}: actions have shape {acts.shape}, expected (T, {act_dim}).")
        if not (np.issubdtype(obs.dtype, np.number) and np.issubdtype(acts.dtype, np.number)):
            raise TypeError(f"Demonstration {k}: observations and actions must be numeric arrays.")
        if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(acts))):
            bad = "observations" if not np.all(np.isfinite(obs)) else "actions"
            raise ValueError(f"Demonstration {k} has NaN or inf in its {bad}; drop or repair that trajectory.")
        if len(acts) < max(horizon, 1):
            raise ValueError(
                f"Demonstration {k} has {len(acts)} transitions ({len(obs)} states), but the horizon tau={horizon} "
                f"needs at least {horizon + 1} states. Pass a smaller horizon= (and "
                "controller_horizon=) or longer trajectories."
            )

    all_obs = np.concatenate([np.asarray(t.obs) for t in trajs])
    all_acts = np.concatenate([np.asarray(t.acts) for t in trajs])
    if observation_space is None:
        observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    if action_space is None:
        low, high = all_acts.min(axis=0).astype(np.float32), all_acts.max(axis=0).astype(np.float32)
        action_space = spaces.Box(low, np.maximum(high, low + 1e-6), dtype=np.float32)
    for name, arr, space in (("observations", all_obs, observation_space), ("actions", all_acts, action_space)):
        slack = 1e-5 * (1 + np.abs(arr))
        if np.any(arr < space.low - slack) or np.any(arr > space.high + slack):
            raise ValueError(f"Some demonstrated {name} lie outside the given space {space}; pass the env's own space.")
    return trajs, observation_space, action_space


class UnidentifiableActionWarning(UserWarning):
    """The demonstrations' actions are almost a function of their states (:func:`action_excitation`)."""


#: Below this :func:`action_excitation`, ``RMBIL`` warns that the action's effect is not identifiable from the data.
#: Calibrated on the shipped demonstrations (``docs/results.md``, "Can the data tell what an action does?"): with 5 or
#: more demonstrations every deterministic kind reads 0.0000-0.0029 and every stochastic kind 0.05-0.55, except
#: HalfCheetah's, whose expert explores little (0.002-0.005, against 0.0000-0.0001 for its deterministic kind). One
#: demonstration reads higher (Hopper's and Walker2d's deterministic kinds: 0.007-0.008).
EXCITATION_WARNING = 0.01


def warn_if_unidentifiable(excitation: float, stacklevel: int = 2) -> None:
    """Warns (:class:`UnidentifiableActionWarning`) when ``excitation`` (:func:`action_excitation`) is below
    :data:`EXCITATION_WARNING`, naming what the fit then rests on and the data that would fix it.

    Args:
        excitation: The demonstrations' unexplained action share.
        stacklevel: As in :func:`warnings.warn`, counted from this function's caller (1: the caller's line).
    """
    if excitation >= EXCITATION_WARNING:
        return
    warnings.warn(
        f"Only {excitation:.2%} of the demonstrated actions' variance is not explained by their states: the actions "
        "are almost a function of the state, so the data do not say what an action does: the Neural ODE learns it only "
        "by interpolating between states, and nothing checks that it did. The policy then rests on its action terms "
        "(action_consistency, generator_action_consistency; keep them above 0), not on tracking through the model. "
        "Demonstrations with exploration noise (the expert's stochastic actions) make the action's effect "
        "identifiable.",
        UnidentifiableActionWarning,
        stacklevel=stacklevel + 1,
    )


_CHI2_1_MEDIAN = 0.454936  # median of a chi-squared variable with one degree of freedom


@torch.no_grad()
def action_excitation(trajs: Sequence[types.Trajectory], max_queries: int = 2000, seed: int = 0) -> float:
    """Share of the demonstrated actions' variance that their states do not explain (0: a function of the state).

    Offline, from the data alone. Each of up to ``max_queries`` demonstrated states is predicted from its ``2 d + 4``
    nearest neighbours (``d`` state dimensions, on standardized states and actions, itself left out) by a local affine
    fit with a small ridge; the variance of that prediction's error, per action dimension and estimated robustly (median
    squared error / 0.455, exact for Gaussian errors), is the result. An expert that explores (Gaussian action noise)
    leaves a share about its noise's; a deterministic smooth expert leaves about 0, and then a dynamics model fitted to
    the data cannot tell the action's effect from the state's (closed-loop data: ``NOTES.md`` measured an
    input-sensitivity R^2 of 0.31 on such Hopper data, 0.88 with exploration). The few states at the switch of a
    discontinuous expert do not move the median; one demonstration reads a little higher than many.

    Args:
        trajs: The demonstrations.
        max_queries: States tested (a random subset, seeded by ``seed``).
        seed: Seed of the subset.

    Returns:
        The unexplained share, about 0 to 1.
    """
    x = np.concatenate([np.asarray(t.obs[:-1], np.float64) for t in trajs])
    u = np.concatenate([np.asarray(t.acts, np.float64) for t in trajs])
    varying = x.std(axis=0) > 1e-8
    x = (x[:, varying] - x[:, varying].mean(axis=0)) / x[:, varying].std(axis=0)
    u = (u - u.mean(axis=0)) / (u.std(axis=0) + 1e-8)
    X, U = torch.as_tensor(x), torch.as_tensor(u)
    d = X.shape[1]
    k = min(2 * d + 4, len(X) - 1)
    ridge = 1e-2 * k * torch.eye(d + 1, dtype=X.dtype)
    ridge[0, 0] = 0.0  # the intercept is not shrunk
    queries = torch.as_tensor(np.random.default_rng(seed).permutation(len(X))[:max_queries])
    errors = []
    for chunk in torch.split(queries, 256):
        dist = torch.cdist(X[chunk], X)
        dist[torch.arange(len(chunk)), chunk] = float("inf")
        nn = dist.topk(k, largest=False).indices
        a = torch.cat([torch.ones(len(chunk), k, 1, dtype=X.dtype), X[nn] - X[chunk, None]], dim=-1)
        coef = torch.linalg.solve(a.transpose(1, 2) @ a + ridge, a.transpose(1, 2) @ U[nn])
        errors.append((U[chunk] - coef[:, 0]).pow(2))  # the fit's intercept predicts the query
    # A robust variance: the median squared error over queries and action dimensions, divided by the median of chi^2_1
    # (sparse starts and saturated actions give a few fits huge errors, which made a mean swing 100x with the subset).
    return float(torch.cat(errors).median() / _CHI2_1_MEDIAN)


def split_heldout(
    trajs: Sequence[types.Trajectory], fraction: float, horizon: int
) -> tuple[list[types.Trajectory], list[types.Trajectory]]:
    """Training and held-out demonstrations, for the held-out losses that stop the training phases.

    The last ``fraction`` of the steps of every trajectory is held out (its tail, as a trajectory of its own), so
    that every demonstration, and the states it starts from, stays in training whatever their number. A trajectory
    whose head or tail would be shorter than ``horizon`` steps stays whole in training.

    Returns:
        ``(training trajectories, held-out trajectories)``; the second is empty when nothing is held out.
    """
    train, held = [], []
    for traj in trajs:
        steps = len(traj.acts)
        k = int(round(steps * (1 - fraction)))
        if fraction <= 0 or k < horizon or steps - k < horizon:
            train.append(traj)
            continue
        obs, acts = np.asarray(traj.obs), np.asarray(traj.acts)
        train.append(types.Trajectory(obs=obs[: k + 1], acts=acts[:k], infos=None, terminal=False))
        held.append(types.Trajectory(obs=obs[k:], acts=acts[k:], infos=None, terminal=traj.terminal))
    return train, held


def normalized_step_std(trajs: Sequence[types.Trajectory], obs_norm: torch.nn.Module, device: torch.device) -> torch.Tensor:
    """Per-dimension std of one demonstrated step ``x_{t+1} - x_t`` of the normalized state over ``trajs``, floored at
    1e-3: the scale of ``x_r - x`` for the controller's and the generator's inputs (``obs_norm`` must be fitted)."""
    steps = torch.cat(
        [torch.diff(obs_norm(torch.as_tensor(np.asarray(t.obs, np.float32), device=device)), dim=0) for t in trajs]
    )
    return steps.std(dim=0, unbiased=False).clamp_min(1e-3)


@dataclass
class WindowDataset:
    """All demonstrations as flat, normalized tensors, with the start index of every window of ``tau`` steps.

    Attributes:
        states: Normalized states of all trajectories back to back, ``(N_states, obs_dim)``.
        actions: Normalized actions aligned with ``states`` (the last row of each trajectory is padding).
        starts: Flat indices ``i`` such that ``states[i : i + tau + 1]`` lies inside one trajectory.
        pairs: Flat indices ``i`` such that ``(states[i], states[i + 1])`` is a transition (for the generator).
    """

    states: torch.Tensor
    actions: torch.Tensor
    starts: torch.Tensor
    pairs: torch.Tensor

    @classmethod
    def build(cls, trajs: Sequence[types.Trajectory], horizon: int, obs_norm, act_norm, device: torch.device) -> WindowDataset:
        """Flattens and normalizes ``trajs`` (normalizers must already be fitted)."""
        states, actions, starts, pairs, offset = [], [], [], [], 0
        for traj in trajs:
            obs = np.asarray(traj.obs, dtype=np.float32)
            acts = np.asarray(traj.acts, dtype=np.float32)
            T = len(acts)
            states.append(obs)
            actions.append(np.concatenate([acts, acts[-1:]]))
            starts.append(offset + np.arange(T - horizon + 1))
            pairs.append(offset + np.arange(T))
            offset += T + 1
        with torch.no_grad():
            s = obs_norm(torch.as_tensor(np.concatenate(states), device=device))
            a = act_norm(torch.as_tensor(np.concatenate(actions), device=device))
        return cls(
            states=s,
            actions=a,
            starts=torch.as_tensor(np.concatenate(starts), device=device),
            pairs=torch.as_tensor(np.concatenate(pairs), device=device),
        )

    def windows(self, idx: torch.Tensor, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
        """States ``(B, tau + 1, obs_dim)`` and actions ``(B, tau, act_dim)`` of the windows starting at ``idx``."""
        rows = idx[:, None] + torch.arange(horizon + 1, device=idx.device)
        return self.states[rows], self.actions[rows[:, :-1]]


def phase_windows(
    trajs: Sequence[types.Trajectory],
    fraction: float,
    horizon: int,
    controller_horizon: int,
    obs_norm,
    act_norm,
    device: torch.device,
) -> tuple[WindowDataset, WindowDataset | None, WindowDataset, WindowDataset | None]:
    """The training and held-out windows of phase 1 (``horizon`` steps) and of the controller phases
    (``controller_horizon`` steps; the same objects when the two are equal), split by :func:`split_heldout` at
    phase 1's horizon, so that phase 1's windows do not depend on ``controller_horizon``.

    Returns:
        ``(training, held-out, controller training, controller held-out)``; a held-out set is None without one.

    Raises:
        ValueError: If no training window is ``controller_horizon`` steps long.
    """
    train, held = split_heldout(trajs, fraction, horizon)
    build = lambda part, tau: WindowDataset.build(part, tau, obs_norm, act_norm, device)  # noqa: E731
    data, val = build(train, horizon), build(held, horizon) if held else None
    if controller_horizon == horizon:
        return data, val, data, val
    ctrl_data, ctrl_val = build(train, controller_horizon), build(held, controller_horizon) if held else None
    if len(ctrl_data.starts) == 0:
        raise ValueError(
            f"No training window is controller_horizon={controller_horizon} steps long: pass a smaller "
            "controller_horizon or validation_fraction, or longer demonstrations."
        )
    return data, val, ctrl_data, ctrl_val
