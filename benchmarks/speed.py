"""Speed of RMBIL's training phases and of ``predict``, against the machine's fp32 matmul peak and imitation's BC; and
whole fits beside the harness BC.

``python -m benchmarks.speed fit`` fits, one after the other in one process (so that the times compare): one policy
of the harness BC (``benchmarks.methods.bc`` with its defaults; its ensemble of ``n_members`` policies costs that
many times more) and RMBIL (``--preset``, the env's spaces and sample period) on
the first ``--demos`` shipped Hopper-v4 demonstrations with training seed 0, and both on the 2-state pendulum of
:mod:`benchmarks.pendulum` (30 demonstrations of 200 steps, 6000 transitions). It prints the fit times, their ratio,
the normalized returns (Hopper: ``--episodes`` episodes on the demos sweep's evaluation stream of seed 0; pendulum:
100 start states) and the share of the matmul peak of RMBIL's training step; ``--json`` writes them. ``--quick``
shrinks everything to check the command (tiny preset, 2 demonstrations, 2 BC passes).

Run ``python -m benchmarks.speed`` (add ``--presets default paper`` or ``--threads N``). For each preset it times one
training iteration (one batch) of every phase at Hopper-sized dimensions (obs 11, act 3), counts the vector-field
evaluations the solver made, and reports:

* transitions/s: state transitions integrated per second (batch x horizon / time of one iteration);
* GFLOP/s and share of peak: the matmul FLOPs of forward + backward over the time, against the best ``torch.mm``
  rate measured in the same run. A trained network's backward costs twice its forward (input and weight gradients),
  so it counts 3x its forward FLOPs; the frozen dynamics of the controller phases only back-propagates to its input
  and counts 2x;
* GEMMs alone: the same matmuls (forward, input and weight gradients of every layer, at the preset's batch) with
  nothing else, :func:`gemm_ceiling_gflops`: the share of the peak that the networks' shapes allow at all;
* ``predict`` latency on one observation against imitation's BC policy with the same hidden layers (4 x 320 ELU, the
  paper's baseline size: RMBIL's inference path is decoder 2 x 320 + controller 2 x 320).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from imitation.algorithms import bc
from imitation.data import types
from torch import nn

from benchmarks.methods.evaluation import alternating_seconds, median_seconds
from sb3_rmbil import RMBIL

OBS_DIM, ACT_DIM = 11, 3


def matmul_peak_gflops(sizes: tuple[int, ...] = (256, 512, 1024, 2048), repeats: int = 5) -> float:
    """Best fp32 ``torch.mm`` rate over ``sizes``, in GFLOP/s."""
    best = 0.0
    for n in sizes:
        a, b = torch.randn(n, n), torch.randn(n, n)
        torch.mm(a, b)
        reps = max(1, int(2e9 / (2 * n**3)))
        for _ in range(repeats):
            start = time.perf_counter()
            for _ in range(reps):
                torch.mm(a, b)
            best = max(best, 2 * n**3 * reps / (time.perf_counter() - start) / 1e9)
    return best


def gemm_ceiling_gflops(module: nn.Module, batch: int, repeats: int = 5, seconds: float = 0.2) -> float:
    """The rate of the matmuls alone of one forward and backward of ``module``'s ``nn.Linear`` layers at ``batch``.

    For each layer ``in -> out``: ``(batch, in) @ (in, out)`` (forward), ``(batch, out) @ (out, in)`` (input
    gradient) and ``(in, batch) @ (batch, out)`` (weight gradient), back to back, best of ``repeats`` timings of
    about ``seconds`` each. It is the most a training step at these shapes can reach: no activation, solver or Python
    time, only the GEMMs. Against :func:`matmul_peak_gflops` it says what share of the peak the shapes allow.
    """
    layers = [m for m in module.modules() if isinstance(m, nn.Linear)]
    mats = [(torch.randn(batch, m.in_features), torch.randn(m.in_features, m.out_features)) for m in layers]
    grads = [torch.randn(batch, m.out_features) for m in layers]
    flops = sum(3 * 2 * batch * m.in_features * m.out_features for m in layers)

    def run() -> None:
        for (x, w), g in zip(mats, grads, strict=True):
            torch.mm(x, w)
            torch.mm(g, w.T)
            torch.mm(x.T, g)

    run()
    start = time.perf_counter()
    run()
    reps = max(1, int(seconds / max(time.perf_counter() - start, 1e-6)))
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(reps):
            run()
        best = max(best, flops * reps / (time.perf_counter() - start) / 1e9)
    return best


def _linear_flops(module: nn.Module) -> int:
    """Forward FLOPs per sample of all ``nn.Linear`` layers in ``module``."""
    return sum(2 * m.in_features * m.out_features for m in module.modules() if isinstance(m, nn.Linear))


def _synthetic_demos(n: int = 8, length: int = 300, seed: int = 0) -> list[types.Trajectory]:
    rng = np.random.default_rng(seed)
    trajs = []
    for _ in range(n):
        obs = np.cumsum(rng.normal(scale=0.05, size=(length + 1, OBS_DIM)), axis=0).astype(np.float32)
        trajs.append(types.Trajectory(obs, rng.uniform(-1, 1, size=(length, ACT_DIM)).astype(np.float32), None, True))
    return trajs


class _EvalCounter:
    """Counts calls of a module's forward (vector-field evaluations)."""

    def __init__(self, module: nn.Module) -> None:
        self.calls = 0
        module.register_forward_hook(self._hook)

    def _hook(self, *_) -> None:
        self.calls += 1


def _time(fn: Callable[[], None], repeats: int) -> float:
    return median_seconds(fn, repeats)


def time_phases(preset: str, repeats: int) -> dict[str, dict[str, float]]:
    """Times one iteration of each phase of ``preset``; returns per-phase seconds, transitions/s and GFLOP/s."""
    model = RMBIL(_synthetic_demos(), preset=preset, rng=np.random.default_rng(0), device="cpu", sample_period=1.0)
    cfg, data = model.config, model._data
    counter = _EvalCounter(model.dynamics.field)
    batch = data.starts[: cfg.batch_size]
    if len(batch) < cfg.batch_size:
        batch = data.starts[torch.randint(len(data.starts), (cfg.batch_size,))]
    f_dyn, f_ctrl, f_gen = _linear_flops(model.dynamics.field), _linear_flops(model.controller), _linear_flops(model.generator)

    def dynamics_step() -> None:
        states, actions = data.windows(batch, cfg.horizon)
        loss = torch.mean((model.dynamics.rollout(states[:, 0], actions, model.sample_period)[:, 1:] - states[:, 1:]) ** 2)
        loss.backward()

    def controller_step(noise: bool) -> Callable[[], None]:
        from sb3_rmbil.noise_injection import StateNoiseInjection

        injection = StateNoiseInjection(cfg.sigma_x, cfg.noise_mode, cfg.noise_target) if noise else None

        def run() -> None:
            model.dynamics.requires_grad_(False)
            loss = model._tracking_loss(batch, injection)
            loss.backward()
            model.dynamics.requires_grad_(True)

        return run

    def generator_step() -> None:
        loss, _, _ = model.generator.loss(data.states[batch + 1], data.states[batch], cfg.kl_weight, data.actions[batch])
        loss.backward()

    ceilings = {
        "dynamics": gemm_ceiling_gflops(model.dynamics.field, cfg.batch_size),
        "controller": gemm_ceiling_gflops(model.controller, cfg.batch_size),
        "generator": gemm_ceiling_gflops(model.generator, cfg.batch_size),
    }
    ceilings["robust"] = ceilings["controller"]
    results = {}
    for phase, fn, per_transition_flops in (
        ("dynamics", dynamics_step, None),
        ("controller", controller_step(False), f_ctrl),
        ("robust", controller_step(True), f_ctrl),
        ("generator", generator_step, f_gen),
    ):
        counter.calls = 0
        seconds = _time(fn, repeats)
        evals = counter.calls / (repeats + 1)
        transitions = cfg.batch_size * (1 if phase == "generator" else cfg.horizon)
        dyn_factor = {"dynamics": 3, "controller": 2, "robust": 2, "generator": 0}[phase]
        if phase in ("controller", "robust") and cfg.action_consistency > 0:
            per_transition_flops = 2 * f_ctrl  # the action-consistency term runs the controller on the expert's states too
        flops = dyn_factor * evals * cfg.batch_size * f_dyn + 3 * transitions * (per_transition_flops or 0)
        results[phase] = {
            "seconds_per_iteration": seconds,
            "transitions_per_s": transitions / seconds,
            "field_evals_per_transition": evals / max(cfg.horizon, 1) if phase != "generator" else 0.0,
            "gflops": flops / seconds / 1e9,
            # The controller phases also run the frozen dynamics: their ceiling is the controller's, an upper bound.
            "gemm_ceiling_gflops": ceilings[phase],
        }
    return results


def predict_latency(repeats: int = 2000) -> dict[str, float]:
    """Median ``predict`` time on one observation: RMBIL's policy against BC's with the same hidden layers, called in
    turn; ``ratio`` is the median of the paired ratios."""
    obs_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
    act_space = gym.spaces.Box(-1, 1, (ACT_DIM,), np.float32)
    rmbil = RMBIL(
        _synthetic_demos(2, 50), observation_space=obs_space, action_space=act_space, preset="default", sample_period=1.0
    )
    from stable_baselines3.common.policies import ActorCriticPolicy

    bc_policy = ActorCriticPolicy(obs_space, act_space, lambda _: 1e-3, net_arch=[320] * 4, activation_fn=nn.ELU)
    bc_trainer = bc.BC(observation_space=obs_space, action_space=act_space, rng=np.random.default_rng(0), policy=bc_policy)
    obs = np.zeros(OBS_DIM, dtype=np.float32)
    calls = {
        name: (lambda p=p: p.predict(obs, deterministic=True))
        for name, p in (("rmbil", rmbil.policy), ("bc", bc_trainer.policy))
    }
    times = alternating_seconds(calls, repeats, warmup=20)
    out = {f"{name}_predict_us": float(np.median(t)) * 1e6 for name, t in times.items()}
    out["ratio"] = float(np.median(times["rmbil"] / times["bc"]))
    return out


def fit_times(
    preset: str, n_demos: int, episodes: int, quick: bool = False, bc_members: int = 1, rmbil_members: int = 1
) -> dict[str, float]:
    """Fit times and returns of the harness BC and of RMBIL on Hopper-v4 and on the 2-state pendulum (see above).

    ``bc_members`` BC policies (the harness's ensemble has 5) and ``rmbil_members`` RMBIL fits (an
    ``RMBILEnsemble``; member ``m`` has seed ``m * MEMBER_SEED_STRIDE``) are fitted and timed as one each."""
    from benchmarks import pendulum
    from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
    from benchmarks.methods.bc import BC_DEFAULTS, train_bc
    from benchmarks.methods.evaluation import evaluate_returns
    from benchmarks.seeds import DEMOS_EVAL_SEED, MEMBER_SEED_STRIDE, eval_seed
    from sb3_rmbil import RMBILEnsemble
    from sb3_rmbil import demos as shipped

    # One BC policy: the harness's ensemble trains n_members of them one after the other, so it costs n_members times.
    bc_settings = dict(BC_DEFAULTS, n_members=bc_members, **(dict(n_epochs=2) if quick else {}))
    rmbil_settings = dict(preset="tiny") if quick else dict(preset=preset)
    out: dict[str, float] = {}
    env = gym.make("Hopper-v4")
    tasks = {
        "hopper": (
            load_demos("Hopper-v4", demo_indices(n_demos, 0, n_shipped("Hopper-v4"))),
            env.observation_space,
            env.action_space,
            env.unwrapped.dt,
        ),
        "pendulum": (
            pendulum.make_demos(4 if quick else 30, seed=0, noise_std=2.0),
            pendulum.TorquePendulumEnv.observation_space,
            pendulum.TorquePendulumEnv.action_space,
            pendulum.SAMPLE_PERIOD,
        ),
    }
    for task, (trajs, obs_space, act_space, dt) in tasks.items():
        start = time.perf_counter()
        bc_policy = train_bc(trajs, obs_space, act_space, 0, bc_settings, progress_bar=False).policy
        out[f"{task}_bc_fit_s"] = time.perf_counter() - start
        start = time.perf_counter()
        kwargs = dict(observation_space=obs_space, action_space=act_space, sample_period=dt, device="cpu", **rmbil_settings)
        if rmbil_members == 1:
            model = RMBIL(trajs, rng=np.random.default_rng(0), **kwargs).learn(progress_bar=False)
            history = model.history
        else:
            seeds = [m * MEMBER_SEED_STRIDE for m in range(rmbil_members)]
            model = RMBILEnsemble(trajs, n_members=rmbil_members, seeds=seeds, **kwargs).learn(progress_bar=False)
            history = model.members[0].history
        out[f"{task}_rmbil_fit_s"] = time.perf_counter() - start
        out[f"{task}_ratio"] = out[f"{task}_rmbil_fit_s"] / out[f"{task}_bc_fit_s"]
        out[f"{task}_rmbil_phases"] = {  # member 0's, for an ensemble
            r.phase: dict(epochs=r.epochs, status=r.status, seconds=r.seconds) for r in history
        }
        for name, policy in (("bc", bc_policy), ("rmbil", model.policy)):
            if task == "pendulum":
                out[f"{task}_{name}_normalized"] = pendulum.normalized_return(policy, 100, seed=DEMOS_EVAL_SEED)
            else:
                returns, _ = evaluate_returns(policy, "Hopper-v4", episodes, eval_seed(DEMOS_EVAL_SEED, 0))
                out[f"{task}_{name}_normalized"] = float(np.mean(shipped.normalize_return("Hopper-v4", np.array(returns))))
    return out


def main_fit(argv: list[str]) -> None:
    """``python -m benchmarks.speed fit``."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.speed fit", description="Fits beside the harness BC.")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--demos", type=int, default=50)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--bc-members", type=int, default=1, help="BC policies fitted (the harness's BC has 5)")
    parser.add_argument("--rmbil-members", type=int, default=1, help="RMBIL fits (an RMBILEnsemble when > 1)")
    parser.add_argument("--json", help="also write the results to this file (never overwritten)")
    args = parser.parse_args(argv)
    if args.json and Path(args.json).exists():
        parser.error(f"--json {args.json} exists; results are never overwritten: name a new file")
    torch.set_num_threads(args.threads)
    peak = matmul_peak_gflops()
    phases = time_phases("tiny" if args.quick else args.preset, 2 if args.quick else 5)
    trained = {k: v for k, v in phases.items() if k != "generator"}
    n_demos = 2 if args.quick else args.demos
    report = fit_times(
        args.preset, n_demos, 2 if args.quick else args.episodes, args.quick, args.bc_members, args.rmbil_members
    )
    report.update(
        threads=args.threads,
        matmul_peak_gflops=peak,
        step_share_of_peak={k: v["gflops"] / peak for k, v in trained.items()},
        bc_members=args.bc_members,
        rmbil_members=args.rmbil_members,
    )
    print(f"{args.threads} threads, fp32 matmul peak {peak:.0f} GFLOP/s, preset {args.preset!r}")
    bc, rmbil = f"BC ({args.bc_members} policies)", f"RMBIL ({args.rmbil_members} fits)"
    for task, label in (("hopper", f"Hopper-v4, {n_demos} demos"), ("pendulum", "2-state pendulum")):
        print(
            f"{label}: {bc} fit {report[f'{task}_bc_fit_s']:.0f} s, {rmbil} fit {report[f'{task}_rmbil_fit_s']:.0f} s, "
            f"ratio {report[f'{task}_ratio']:.2f}; normalized return BC {report[f'{task}_bc_normalized']:.3f}, "
            f"RMBIL {report[f'{task}_rmbil_normalized']:.3f}"
        )
    print("training step, share of peak: " + ", ".join(f"{k} {100 * v:.0f}%" for k, v in report["step_share_of_peak"].items()))
    if args.json:
        with open(args.json, "x") as f:
            json.dump(report, f, indent=2)


def main() -> None:
    if sys.argv[1:2] == ["fit"]:
        main_fit(sys.argv[2:])
        return
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presets", nargs="+", default=["default", "paper"])
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", help="also write the results to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    peak = matmul_peak_gflops()
    report = {"threads": args.threads, "matmul_peak_gflops": peak, "presets": {}}
    print(f"fp32 matmul peak ({args.threads} threads): {peak:.0f} GFLOP/s")
    print(
        f"{'preset':8} {'phase':10} {'ms/iter':>9} {'transitions/s':>14} {'evals/trans':>11} {'GFLOP/s':>8} {'% peak':>7} "
        f"{'GEMMs alone, % peak':>20}"
    )
    for preset in args.presets:
        phases = time_phases(preset, args.repeats)
        report["presets"][preset] = phases
        for phase, r in phases.items():
            print(
                f"{preset:8} {phase:10} {1e3 * r['seconds_per_iteration']:9.1f} {r['transitions_per_s']:14,.0f} "
                f"{r['field_evals_per_transition']:11.1f} {r['gflops']:8.1f} {100 * r['gflops'] / peak:6.0f}% "
                f"{100 * r['gemm_ceiling_gflops'] / peak:19.0f}%"
            )
    latency = predict_latency()
    report["predict"] = latency
    print(
        f"predict, one observation: RMBIL {latency['rmbil_predict_us']:.0f} us, BC (4x320) {latency['bc_predict_us']:.0f} us, "
        f"ratio {latency['ratio']:.2f}"
    )
    if args.json:
        with open(args.json, "x") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
