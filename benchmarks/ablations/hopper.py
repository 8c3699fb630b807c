"""Ablation of the options that make RMBIL imitate on Hopper-v4 (no interaction during training).

Each cell is (variant, number of demonstrations, seed). Evaluation uses the harness's ``evaluate_returns`` on its
demos-sweep stream (:mod:`benchmarks.seeds`; cells written before that used ``10_000 + seed``, which overlaps the
reference returns' stream, and are kept as they were). Variants that share the dynamics settings share one trained
Neural ODE and one CVAE per (n_demos, seed), cached under the run folder, so the table isolates the controller
options. Every cell records its fit time, the diagnostics of :meth:`sb3_rmbil.RMBIL.diagnose` on held-out
demonstrations, and the return over evaluation episodes (termination honoured, normalized with the shipped
reference returns).

Run ``python -m benchmarks.ablations.hopper --variants paper,ac --demos 50 --seeds 0 --episodes 50``. Finished cells
are skipped; nothing already written is overwritten.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.policies import BasePolicy

from benchmarks.methods.bc import BC_DEFAULTS, train_bc
from benchmarks.methods.evaluation import evaluate_returns
from benchmarks.methods.policies import save_policy_state
from benchmarks.seeds import DEMOS_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL, demos, diagnostics
from sb3_rmbil.registry import Registry

ENV_ID = "Hopper-v4"
HELD_OUT = 5  # deterministic-kind episodes used for the diagnostics (never trained on)

#: Settings of the Neural ODE and CVAE shared by every variant (one fit per n_demos and seed).
BASE: dict[str, Any] = dict(
    preset="rk4",  # the default preset when this ablation was run (issue #14 changed the default)
    dynamics_epochs=60,
    generator_epochs=40,
    lr_decay_every=20,
    windows_per_epoch=20480,
)

#: The default preset's controller options (the overrides below are relative to the preset).
DEFAULT: dict[str, Any] = dict(action_consistency=1.0, sigma_x=0.01, noise_mode="every_step")

#: The variants: overrides of the controller phases (the keys of ``DYNAMICS_KEYS`` fork the cached dynamics).
VARIANTS: Registry[dict[str, Any]] = Registry(
    "ablation variant",
    {
        # The paper's procedure at CPU size: K_n = 0.1, tau = 10, every-step noise 0.25 (Table 3).
        # Every variant sets action_consistency explicitly: a cached model carries the preset of the day it was saved.
        "paper": dict(sigma_x=0.25, noise_mode="every_step", action_consistency=0.0),
        "mbil": dict(sigma_x=0.0, action_consistency=0.0),
        # (f) action consistency (beyond the paper): + ||pi(K_n (x_{t+1} - x_t), x_t) - u_t||^2 on the expert's states.
        "ac": dict(action_consistency=1.0, sigma_x=0.0),
        "ac+noise": dict(action_consistency=1.0, sigma_x=0.05, noise_mode="every_step"),
        "ac+noise0.25": dict(action_consistency=1.0, sigma_x=0.25, noise_mode="every_step"),
        "ac+noise0.01": dict(action_consistency=1.0, sigma_x=0.01, noise_mode="every_step"),
        "ac+obsnoise": dict(action_consistency=1.0, sigma_x=0.05, noise_mode="every_step", noise_target="observation"),
        # (c) references that lead back onto the demonstrations: noise on the CVAE's condition.
        "ac+gen": dict(action_consistency=1.0, sigma_x=0.0, generator_noise=0.1),
        # The options below are each one change to the default preset (ac+noise0.01).
        # MBIL with the default preset and the robust phase's 15 epochs given to the controller phase instead, so that
        # it trains as long as RMBIL: the fair "noise injection matters" comparison.
        "ac+40ep": dict(action_consistency=1.0, sigma_x=0.0, controller_epochs=40),
        # (a) structured input-affine dynamics a(x) + G(x) u.
        "default+affine": dict(DEFAULT, dynamics_structure="input_affine"),
        # (b) a longer controller horizon, reached through a curriculum (1 -> 25 over the first 10 epochs).
        "default+tau25c": dict(DEFAULT, horizon=25, horizon_curriculum=10),
        # (c) references that lead back onto the demonstrations.
        "default+gen": dict(DEFAULT, generator_noise=0.1),
        # (d) K_n = 1 at training.
        "default+K1": dict(DEFAULT, gain=1.0),
        # (e) decoupled weight decay on the dynamics.
        "default+wd": dict(DEFAULT, dynamics_weight_decay=0.1),
    },
)
CONTROLLER = dict(controller_epochs=25, robust_epochs=15)
#: Variant keys that need their own Neural ODE (and CVAE), with the defaults they fork from.
DYNAMICS_KEYS: dict[str, Any] = dict(dynamics_structure="mlp", dynamics_weight_decay=0.0)
#: Variant keys that need their own CVAE (the cached one is trained with the defaults).
GENERATOR_KEYS = ("generator_noise", "generator_weight_decay", "latent_dim", "kl_weight")


def _evaluate(policy: BasePolicy, episodes: int, seed: int) -> list[float]:
    """Per-episode returns on the harness's demos-sweep evaluation stream of training seed ``seed``."""
    return evaluate_returns(policy, ENV_ID, episodes, eval_seed(DEMOS_EVAL_SEED, seed))[0]


def _spaces(env: gym.Env) -> dict[str, Any]:
    return dict(observation_space=env.observation_space, action_space=env.action_space, sample_period=env.unwrapped.dt)


def dynamics_tag(dyn: dict[str, Any]) -> str:
    """Cache name of the dynamics options ``dyn`` (one value per key of :data:`DYNAMICS_KEYS`), e.g. ``mlp_wd0.1``."""
    return dyn["dynamics_structure"] + (f"_wd{dyn['dynamics_weight_decay']}" if dyn["dynamics_weight_decay"] else "")


def _dynamics(run: Path, n_demos: int, seed: int, dyn: dict[str, Any], trajs, env) -> tuple[RMBIL, float]:
    """The shared Neural ODE + CVAE of (n_demos, seed, dynamics options): trained once, then loaded."""
    path = run / "cache" / f"dynamics_{dynamics_tag(dyn)}_{n_demos}demos_seed{seed}.zip"
    if path.exists():
        return RMBIL.load(path, demonstrations=trajs), json.loads(path.with_suffix(".json").read_text())["seconds"]
    torch.manual_seed(seed)
    model = RMBIL(trajs, rng=np.random.default_rng(seed), **_spaces(env), **dyn, **BASE)
    start = time.perf_counter()
    model.train_dynamics()
    model.train_generator()
    seconds = time.perf_counter() - start
    model.save(path)
    path.with_suffix(".json").write_text(json.dumps({"seconds": seconds}))
    return model, seconds


def _returns_record(returns: list[float]) -> dict[str, Any]:
    return {
        "raw": returns,
        "mean": float(np.mean(returns)),
        "normalized": float(np.mean(demos.normalize_return(ENV_ID, np.array(returns)))),
    }


def run_bc_cell(n_demos: int, seed: int, episodes: int, kind: str, save_to: Path | None) -> dict[str, Any]:
    """The BC baseline of the harness (imitation's BC, 4 x 320 ELU) on the same demonstrations."""
    env = gym.make(ENV_ID)
    start = time.perf_counter()
    policy = train_bc(
        demos.load(ENV_ID, n_demos, kind=kind), env.observation_space, env.action_space, seed, BC_DEFAULTS, progress_bar=False
    ).policy
    seconds = time.perf_counter() - start
    if save_to is not None:
        save_to.parent.mkdir(parents=True, exist_ok=True)
        save_policy_state(policy, save_to.with_name(save_to.name.removesuffix(".zip") + ".pt"))
    returns = _evaluate(policy, episodes, seed)
    return {
        "variant": "bc",
        "n_demos": n_demos,
        "seed": seed,
        "kind": kind,
        "overrides": dict(BC_DEFAULTS),
        "fit_seconds": seconds,
        "returns": {"-": _returns_record([float(r) for r in returns])},
    }


def run_cell(
    run: Path, variant: str, n_demos: int, seed: int, episodes: int, kind: str, save_to: Path | None = None
) -> dict[str, Any]:
    """Fits and evaluates one cell (saving the fitted model to ``save_to`` when given); returns its record."""
    if variant == "bc":
        return run_bc_cell(n_demos, seed, episodes, kind, save_to)
    env = gym.make(ENV_ID)
    trajs = demos.load(ENV_ID, n_demos, kind=kind)
    held_out = demos.load(ENV_ID, 50, kind="deterministic" if kind == "stochastic" else "stochastic")[-HELD_OUT:]
    overrides = {**CONTROLLER, **VARIANTS[variant]}
    dyn = {key: overrides.pop(key, default) for key, default in DYNAMICS_KEYS.items()}
    base, dyn_seconds = _dynamics(run, n_demos, seed, dyn, trajs, env)
    model = base.with_settings(**overrides)  # rescales the controller's input for a new gain, rebuilds windows
    torch.manual_seed(seed)
    start = time.perf_counter()
    if any(key in overrides for key in GENERATOR_KEYS):
        model.generator.load_state_dict(type(model)(trajs, **_spaces(env), **BASE).generator.state_dict())
        model.train_generator()
    model.train_controller()
    model.train_robust()
    ctrl_seconds = time.perf_counter() - start
    if save_to is not None:
        model.save(save_to)
    diag = diagnostics.diagnose(model, held_out, env)
    record: dict[str, Any] = {
        "variant": variant,
        "n_demos": n_demos,
        "seed": seed,
        "kind": kind,
        "overrides": VARIANTS[variant],
        "fit_seconds": dyn_seconds + ctrl_seconds,
        "controller_seconds": ctrl_seconds,
        "diagnostics": diag,
        "history": [dataclasses.asdict(r) for r in model.history],
        "returns": {},
    }
    for gain in (model.config.gain, 1.0, 10.0):
        model.policy.gain = gain
        record["returns"][str(gain)] = _returns_record(_evaluate(model.policy, episodes, seed))
    return record


def table(cell_files: list[Path]) -> str:
    """Markdown table of the cells: normalized return at the training gain (mean and std over seeds x episodes)."""
    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for path in cell_files:
        record = json.loads(path.read_text())
        groups.setdefault((record["variant"], record["n_demos"]), []).append(record)
    lines = [
        "| variant | demos | seeds | episodes per seed | normalized return (training K_n) | raw return | K_n = 1 | K_n = 10 "
        "| fit time (s) | implied action MSE | input-sensitivity R^2 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (variant, n_demos), records in sorted(groups.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        first = {k: v for k, v in records[0]["returns"].items()}
        train_key = next(iter(first))

        def pooled(key: str, field: str = "raw", rs=records) -> np.ndarray:
            values = [
                np.asarray(r["returns"][key][field] if field == "raw" else [r["returns"][key][field]])
                for r in rs
                if key in r["returns"]
            ]
            return np.concatenate(values) if values else np.array([np.nan])

        raw = pooled(train_key)
        counts = sorted({len(r["returns"][train_key]["raw"]) for r in records})
        episodes = "/".join(str(c) for c in counts)
        norm = demos.normalize_return(ENV_ID, raw)
        other = []
        for gain in ("1.0", "10.0"):
            vals = pooled(gain) if variant != "bc" else np.array([np.nan])
            other.append("-" if np.isnan(vals).all() else f"{np.mean(demos.normalize_return(ENV_ID, vals)):.2f}")
        diag = [r.get("diagnostics", {}) for r in records]
        iam = np.mean([d["implied_action_mse"] for d in diag]) if diag[0] else np.nan
        r2 = np.mean([d["input_sensitivity_r2"] for d in diag]) if diag[0] else np.nan
        lines.append(
            f"| {variant} | {n_demos} | {len(records)} | {episodes} | {np.mean(norm):.3f} ± {np.std(norm):.3f} "
            f"| {np.mean(raw):.0f} "
            f"| {other[0]} | {other[1]} | {np.mean([r['fit_seconds'] for r in records]):.0f} "
            f"| {'-' if np.isnan(iam) else f'{iam:.4f}'} | {'-' if np.isnan(r2) else f'{r2:.3f}'} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"bc or any of {sorted(VARIANTS)}")
    parser.add_argument("--demos", default="50")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--kind", default="stochastic", choices=demos.KINDS)
    parser.add_argument("--run", default="benchmarks/results/ablation_hopper")
    parser.add_argument("--table", nargs="+", metavar="RUN", help="only print the table of these runs' cells")
    args = parser.parse_args()
    if args.table:
        print(table([p for run in args.table for p in sorted(Path(run, "cells").glob("*.json"))]), end="")
        return
    torch.set_num_threads(1)
    run = Path(args.run)
    (run / "cells").mkdir(parents=True, exist_ok=True)
    for n_demos in [int(n) for n in args.demos.split(",")]:
        for seed in [int(s) for s in args.seeds.split(",")]:
            for variant in args.variants.split(","):
                if variant != "bc":
                    try:
                        VARIANTS.check(variant)
                    except ValueError as err:
                        raise SystemExit(f"error: {err}") from None
                cell = run / "cells" / f"{variant}_{args.kind}_{n_demos}demos_seed{seed}.json"
                if cell.exists():
                    continue
                model_path = run / "models" / (cell.name[: -len(".json")] + ".zip")
                record = run_cell(run, variant, n_demos, seed, args.episodes, args.kind, save_to=model_path)
                with open(cell, "x") as f:
                    json.dump(record, f, indent=1)
                best = max(record["returns"].items(), key=lambda kv: kv[1]["mean"])
                print(
                    f"{variant:18} {n_demos:3d} demos seed {seed}: fit {record['fit_seconds']:.0f} s, "
                    + ", ".join(f"K_n={g}: {r['mean']:.0f} ({r['normalized']:.2f})" for g, r in record["returns"].items())
                    + f" | best K_n {best[0]}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
