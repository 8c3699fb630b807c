"""The dynamics-accuracy experiment (appendix D): RMBIL's Neural ODE against a one-step MLP, open loop on held-out
demonstrations.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from imitation.data import types
from torch import nn

from benchmarks import methods as M
from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from benchmarks.harness.config import HarnessConfig
from benchmarks.harness.executors import run_waves
from benchmarks.harness.storage import env_tag, read_json, replace_file, write_cell, write_once
from benchmarks.reporting import plotting
from benchmarks.reporting.tables import dynamics_markdown, to_csv
from sb3_rmbil import RMBIL, demos
from sb3_rmbil.networks import mlp
from sb3_rmbil.training import Phase, PhaseRunner, quiet_logger

#: Open-loop horizon of the dynamics experiment (appendix D: 200 steps for Hopper/Walker2d, 50 for HalfCheetah).
DYNAMICS_STEPS: dict[str, int] = {"Hopper": 200, "Walker2d": 200, "HalfCheetah": 50}


DEFAULT_DYNAMICS_STEPS = 200


class OneStepMLP(nn.Module):
    """The appendix-D baseline: a discrete one-step model ``x_(i+1) = x_i + f_omega(x_i, u_i)`` on normalized data.

    Args:
        state_dim: State size.
        action_dim: Input size.
        hidden: Hidden widths (the Neural ODE's, e.g. 2 x 256).
        activation: Hidden activation (the Neural ODE's).
        residual: Predict the increment (``x + f``, default) or the next state itself (``f``, the paper's literal
            ``x_(i+1) = f_omega(x_i, u_i)``).
    """

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int], activation: str, residual: bool = True) -> None:
        super().__init__()
        self.residual = residual
        self.net = mlp(state_dim + action_dim, state_dim, hidden, activation, last_layer_gain=0.1 if residual else 1.0)

    def forward(self, x: th.Tensor, u: th.Tensor) -> th.Tensor:
        """Next normalized state."""
        out = self.net(th.cat([x, u], dim=-1))
        return x + out if self.residual else out

    def rollout(self, x0: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """Open-loop prediction, ``(batch, horizon + 1, state_dim)`` with ``x_hat[0] = x0``."""
        states = [x0]
        for i in range(actions.shape[1]):
            states.append(self(states[-1], actions[:, i]))
        return th.stack(states, dim=1)


def train_one_step_mlp(
    model: OneStepMLP,
    rmbil: RMBIL,
    trajs: Sequence[types.Trajectory],
    seed: int,
    progress_bar: bool = True,
) -> dict[str, Any]:
    """Fits ``model`` on the one-step loss ``L(tau = 1)`` with the Neural ODE's data, normalization and schedule.

    Same normalized transitions (RMBIL's normalizers), batch size, learning rate and decay, epochs, tolerance and
    gradient clipping as RMBIL's dynamics phase, run by the same loop (:class:`sb3_rmbil.training.PhaseRunner`); an
    epoch is one pass over the transitions.

    Returns:
        ``{"epochs", "loss", "seconds", "batches"}``.
    """
    cfg = dataclasses.replace(rmbil.config, windows_per_epoch=None)
    with th.no_grad():
        xs, us, ys = [], [], []
        for t in trajs:
            obs = rmbil.obs_normalizer(th.as_tensor(np.asarray(t.obs, np.float32)))
            xs.append(obs[:-1])
            ys.append(obs[1:])
            us.append(rmbil.act_normalizer(th.as_tensor(np.asarray(t.acts, np.float32))))
        x, u, y = th.cat(xs), th.cat(us), th.cat(ys)
    phase = Phase(
        "one_step_mlp",
        model,
        cfg.dynamics_lr,
        cfg.dynamics_epochs,
        cfg.dynamics_tol,
        th.arange(len(x)),
        lambda idx: th.mean((model(x[idx], u[idx]) - y[idx]) ** 2),
    )
    result = PhaseRunner(th.Generator().manual_seed(seed)).run(phase, cfg, quiet_logger(), progress_bar)
    return dict(epochs=result.epochs, loss=result.loss, seconds=result.seconds, batches=result.batches)


def dynamics_cell_path(config: HarnessConfig, env_id: str, n_demos: int, seed: int) -> Path:
    """File of one dynamics cell (its predicted trajectories are in the ``.npz`` beside it)."""
    return config.run_dir / "dynamics" / "cells" / env_tag(env_id) / f"n{n_demos}_s{seed}.json"


def dynamics_horizon(env_id: str, config: HarnessConfig) -> int:
    """Open-loop steps of the dynamics experiment for ``env_id``."""
    if config.dyn_steps is not None:
        return config.dyn_steps
    return DYNAMICS_STEPS.get(env_id.split("-")[0], DEFAULT_DYNAMICS_STEPS)


def dynamics_cell(config: HarnessConfig, env_id: str, n: int, seed: int) -> None:
    """Fits both models of one cell, predicts the held-out demonstrations open loop, writes the cell (and its .npz)."""
    path = dynamics_cell_path(config, env_id, n, seed)
    if path.exists():
        return
    total = n_shipped(env_id, config.demo_kind)
    pool = total - config.dyn_heldout
    if pool < 1:
        raise ValueError(f"dynamics: {total} shipped demonstrations cannot hold out {config.dyn_heldout}.")
    train_idx = demo_indices(n, seed, pool)
    held_idx = list(range(pool, total))
    train = load_demos(env_id, train_idx, config.demo_kind, config.max_demo_steps)
    held = demos.load(env_id, None, kind=config.demo_kind)
    held = [held[i] for i in held_idx]
    result, arrays = _dynamics_cell(env_id, train, held, seed, config.learner("rmbil").settings, config)
    result.update(env_id=env_id, n_demos=n, seed=seed, train_indices=train_idx, heldout_indices=held_idx)
    npz = path.with_suffix(".npz")
    if npz.exists():  # left by an interrupted cell: the JSON, written last, is what marks a cell finished
        npz.unlink()
    write_once(npz, _npz_bytes(arrays))
    write_cell(path, result)


def run_dynamics(
    config: HarnessConfig, envs: Sequence[str], n_demos_list: Sequence[int], seeds: Sequence[int]
) -> dict[str, Path]:
    """The dynamics-accuracy experiment (appendix D).

    For each cell: RMBIL (this run's ``rmbil`` settings) runs its dynamics phase only (``train_dynamics``) on
    ``n_demos`` demonstrations drawn from all but the last ``dyn_heldout`` shipped ones; a :class:`OneStepMLP` of the
    same hidden size is fitted on ``L(tau=1)`` with the same data; both predict open loop from the initial state of
    each held-out demonstration under its recorded actions. ``L_eval(s) = 1/n sum_{i<=s} ||x_hat_i - x_e_i||^2`` in
    normalized state units (RMBIL's normalizer), ``n`` = the horizon.

    Returns:
        Paths of the summary files.
    """
    cells = [(e, n, s) for e in envs for n in n_demos_list for s in seeds]
    missing = [c for c in cells if not dynamics_cell_path(config, *c).exists()]
    run_waves(config, [[(dynamics_cell, (config, *c)) for c in missing]], "dynamics")
    return summarize_dynamics(config)


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _dynamics_cell(
    env_id: str,
    train: list[types.TrajectoryWithRew],
    held: list[types.TrajectoryWithRew],
    seed: int,
    rmbil_settings: dict[str, Any],
    config: HarnessConfig,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    obs_space, act_space, dt = M.env_spaces(env_id)
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in rmbil_settings["overrides"].items()}
    th.manual_seed(seed)
    model = RMBIL(
        train,
        observation_space=obs_space,
        action_space=act_space,
        rng=np.random.default_rng(seed),
        device="cpu",
        preset=rmbil_settings["preset"],
        sample_period=dt,
        **overrides,
    )
    node_fit = model.train_dynamics(progress_bar=config.progress)
    cfg = model.config
    th.manual_seed(seed + 1)
    baseline = OneStepMLP(obs_space.shape[0], act_space.shape[0], cfg.dynamics_hidden, cfg.activation, config.dyn_mlp_residual)
    mlp_fit = train_one_step_mlp(baseline, model, train, seed, config.progress)
    steps = min(dynamics_horizon(env_id, config), min(len(t.acts) for t in held))
    with th.no_grad():
        x = th.stack([model.obs_normalizer(th.as_tensor(np.asarray(t.obs[: steps + 1], np.float32))) for t in held])
        u = th.stack([model.act_normalizer(th.as_tensor(np.asarray(t.acts[:steps], np.float32))) for t in held])
        pred = {
            "node": model.dynamics.rollout(x[:, 0], u, model.sample_period),
            "mlp": baseline.rollout(x[:, 0], u),
        }
        errors = {k: ((p - x) ** 2).sum(dim=-1).numpy() for k, p in pred.items()}  # (held, steps + 1)
        raw = {k: model.obs_normalizer.inverse(p).numpy() for k, p in pred.items()}
    result = dict(
        experiment="dynamics",
        steps=steps,
        sample_period=dt,
        units="normalized state (RMBIL's obs normalizer)",
        mlp_residual=config.dyn_mlp_residual,
        rmbil_config=cfg.to_dict(),
        node_fit=dataclasses.asdict(node_fit),
        mlp_fit=mlp_fit,
        sq_error={k: v.tolist() for k, v in errors.items()},
        l_eval={k: (np.cumsum(v, axis=1) / steps).tolist() for k, v in errors.items()},
    )
    arrays = dict(
        true=np.stack([np.asarray(t.obs[: steps + 1], np.float32) for t in held]),
        node=raw["node"],
        mlp=raw["mlp"],
    )
    return result, arrays


def summarize_dynamics(config: HarnessConfig) -> dict[str, Path]:
    """Writes ``dynamics/errors.csv``, ``table.md``, ``plot.png`` (``L_eval`` curves) and ``dims_<env>.png``."""
    root = config.run_dir / "dynamics"
    paths_in = sorted(root.glob("cells/**/*.json")) if root.exists() else []
    if not paths_in:
        return {}
    cells = [read_json(p) for p in paths_in]
    records = []
    for c in cells:
        for model_name, curves in c["l_eval"].items():
            for h, (curve, sq) in enumerate(zip(curves, c["sq_error"][model_name], strict=True)):
                for s, (le, e) in enumerate(zip(curve, sq, strict=True)):
                    records.append(
                        dict(
                            experiment="dynamics",
                            env_id=c["env_id"],
                            n_demos=c["n_demos"],
                            seed=c["seed"],
                            model=model_name,
                            heldout_demo=c["heldout_indices"][h],
                            step=s,
                            sq_error=e,
                            l_eval=le,
                        )
                    )
    paths = dict(csv=root / "errors.csv", table=root / "table.md", plot=root / "plot.png")
    replace_file(paths["csv"], to_csv(records))
    replace_file(paths["table"], dynamics_markdown(cells))
    plotting.plot_dynamics(cells, paths["plot"])
    for env_id in sorted({c["env_id"] for c in cells}):
        first = next(p for p, c in zip(paths_in, cells, strict=True) if c["env_id"] == env_id)
        with np.load(first.with_suffix(".npz")) as arrays:
            out = root / f"dims_{env_tag(env_id)}.png"
            plotting.plot_dimensions(
                {k: arrays[k][0] for k in arrays.files}, read_json(first), out, dt=read_json(first)["sample_period"]
            )
            paths[f"dims_{env_tag(env_id)}"] = out
    return paths
