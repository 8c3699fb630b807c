"""Side-by-side probes behind the speed notes of issue #14 (docs/results.md, "What limits the share of peak").

Run from the repository root, one torch thread::

    python benchmarks/results/speed/probes/probes.py one_step   # odeint per interval against the direct step function
    python benchmarks/results/speed/probes/probes.py compile    # torch.compile of the losses against eager
    python benchmarks/results/speed/probes/probes.py predict    # predict: RMBIL, RMBIL with SB3's set_training_mode, BC
    python benchmarks/results/speed/probes/probes.py profile    # where a robust-phase iteration spends its time
    python benchmarks/results/speed/probes/probes.py activation # a training step with other activations than ELU

Timings alternate single calls of the two sides, so that a slow spell of a shared machine slows both alike, and
report the median of the paired ratios. The model is the default preset on the synthetic Hopper-sized demonstrations
of ``benchmarks.speed`` (obs 11, act 3, batch 512, horizon 10).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from imitation.algorithms import bc
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy

from benchmarks.methods.evaluation import alternating_seconds
from benchmarks.speed import ACT_DIM, OBS_DIM, _synthetic_demos
from sb3_rmbil import RMBIL
from sb3_rmbil.noise_injection import StateNoiseInjection


def _model_and_losses(
    activation: str = "elu",
) -> tuple[RMBIL, Callable[[], torch.Tensor], Callable[[], torch.Tensor]]:
    model = RMBIL(
        _synthetic_demos(),
        preset="default",
        rng=np.random.default_rng(0),
        device="cpu",
        activation=activation,
        sample_period=1.0,
    )
    cfg, data = model.config, model._data
    batch = data.starts[torch.randint(len(data.starts), (cfg.batch_size,), generator=torch.Generator().manual_seed(0))]
    noise = StateNoiseInjection(cfg.sigma_x, cfg.noise_mode, cfg.noise_target)

    def dynamics_loss() -> torch.Tensor:
        states, actions = data.windows(batch, cfg.horizon)
        pred = model.dynamics.rollout(states[:, 0], actions, model.sample_period)
        return torch.mean((pred[:, 1:] - states[:, 1:]) ** 2)

    return model, dynamics_loss, lambda: model._tracking_loss(batch, noise)


def _paired(sides: dict[str, Callable[[], object]], n: int, warmup: int = 2) -> dict[str, float]:
    """Median seconds of each side and the median ratio of every other side to the first, alternating calls."""
    times = alternating_seconds(sides, n, warmup)
    names = list(sides)
    out = {f"{name}_ms": float(np.median(t)) * 1e3 for name, t in times.items()}
    for name in names[1:]:
        out[f"{name}/{names[0]}"] = float(np.median(times[name] / times[names[0]]))
    return out


def one_step(n: int = 40) -> None:
    model, dynamics_loss, robust_loss = _model_and_losses()
    dyn, direct = model.dynamics, model.dynamics._one_step

    def on(path: object, loss: Callable[[], torch.Tensor]) -> Callable[[], None]:
        def run() -> None:
            dyn._one_step = path
            loss().backward()

        return run

    print("dynamics", _paired({"odeint": on(None, dynamics_loss), "one_step": on(direct, dynamics_loss)}, n))
    dyn.requires_grad_(False)
    print("robust", _paired({"odeint": on(None, robust_loss), "one_step": on(direct, robust_loss)}, n))


def compile_(n: int = 30) -> None:
    model, dynamics_loss, robust_loss = _model_and_losses()
    for phase, loss in (("dynamics", dynamics_loss), ("robust", robust_loss)):
        if phase == "robust":
            model.dynamics.requires_grad_(False)
        start = time.perf_counter()
        compiled = torch.compile(loss)
        compiled().backward()
        compiled().backward()
        seconds = time.perf_counter() - start
        sides = {"eager": lambda f=loss: f().backward(), "compiled": lambda f=compiled: f().backward()}
        result = _paired(sides, n)
        print(phase, result, f"compile: {seconds:.1f} s")


def predict(n: int = 3000) -> None:
    obs_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
    act_space = gym.spaces.Box(-1, 1, (ACT_DIM,), np.float32)

    def rmbil_policy() -> BasePolicy:
        return RMBIL(_synthetic_demos(2, 50), observation_space=obs_space, action_space=act_space, sample_period=1.0).policy

    ours, sb3s = rmbil_policy(), rmbil_policy()
    sb3s.set_training_mode = lambda mode: BasePolicy.set_training_mode(sb3s, mode)
    bc_policy = ActorCriticPolicy(obs_space, act_space, lambda _: 1e-3, net_arch=[320] * 4, activation_fn=torch.nn.ELU)
    bc_policy = bc.BC(
        observation_space=obs_space, action_space=act_space, rng=np.random.default_rng(0), policy=bc_policy
    ).policy
    obs = np.zeros(OBS_DIM, dtype=np.float32)
    sides = {
        p: (lambda pol=pol: pol.predict(obs, deterministic=True))
        for p, pol in (("bc", bc_policy), ("rmbil", ours), ("rmbil_sb3_set_training_mode", sb3s))
    }
    print({k: round(v, 4) for k, v in _paired(sides, n, warmup=20).items()})


def profile() -> None:
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    model, _, robust_loss = _model_and_losses()
    model.dynamics.requires_grad_(False)
    for _ in range(3):
        robust_loss().backward()
    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(5):
            robust_loss().backward()
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))
    x, w, b = torch.randn(512, 320), torch.randn(320, 320), torch.randn(320)
    compiled_elu = torch.compile(torch.nn.functional.elu)
    for name, fn in (
        ("addmm (512, 320) x (320, 320)", lambda: torch.addmm(b, x, w)),
        ("elu (512, 320)", lambda: torch.nn.functional.elu(x)),
        ("compiled elu", lambda: compiled_elu(x)),
        ("expm1", lambda: torch.expm1(x)),
        ("exp", lambda: torch.exp(x)),
        ("relu", lambda: torch.relu(x)),
    ):
        print(f"{name}: {_paired({name: fn}, 200)[f'{name}_ms'] * 1e3:.0f} us")


def activation(n: int = 40) -> None:
    """The dynamics and robust steps (loss and backward) with each cheaper activation against ELU, the same shapes."""
    models = {name: _model_and_losses(name) for name in ("elu", "relu", "leakyrelu", "tanh", "silu")}
    for phase, which in (("dynamics", 1), ("robust", 2)):
        if phase == "robust":  # phase 3 trains the controller through the frozen Neural ODE
            for model, *_ in models.values():
                model.dynamics.requires_grad_(False)
        sides = {name: (lambda f=parts[which]: f().backward()) for name, parts in models.items()}
        print(phase, {k: round(v, 3) for k, v in _paired(sides, n).items()})


if __name__ == "__main__":
    torch.set_num_threads(1)
    probes = {"one_step": one_step, "compile": compile_, "predict": predict, "profile": profile, "activation": activation}
    probes[sys.argv[1]]()
