"""A probe: does a longer controller horizon make the present default walk Hopper's terrains better?

Issue #15's target 5 names "longer horizons" as a candidate. The first ablation (``../ablation_hopper``, an older
default) found that horizon 25, reached by a curriculum from 1 over 10 epochs (``default+tau25c``), moved the first
fall on uneven ground from step 416 to 570 (2 seeds). This probe re-measures it with the present default.

One tuning seed, 50 demonstrations, the protocol of ``../hopper_slope_noise_probe`` and ``../hopper_worlds_probe``
(whose one-member rows are the controls: the same seed, data, random streams and episodes): phase 1 with ``rng`` = the
seed and the default's horizon 10, so the Neural ODE is the control's; the controller phase from
``with_settings(horizon=H, horizon_curriculum=C)`` (the same random stream); then the robust phase and the CVAE from
``with_settings(rng=seed + 1)``; 20 episodes of the tuning stream per terrain. ``QUICK=1`` runs a smoke test (one epoch
a phase, 2 episodes). Run it from the repository root with ``PYTHONPATH=.``; the README beside it has the results.
"""

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.experiments.robustness import terrains_for
from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from benchmarks.methods.evaluation import env_spaces
from benchmarks.seeds import TUNE_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL

torch.set_num_threads(1)
ENV = "Hopper-v4"
SEED = int(sys.argv[1]) if len(sys.argv) > 1 else 100
HORIZON = int(sys.argv[2]) if len(sys.argv) > 2 else 25
CURRICULUM = int(sys.argv[3]) if len(sys.argv) > 3 else 10
QUICK = bool(os.environ.get("QUICK"))
OUT = Path(f"/tmp/horizon_probe{'_quick' if QUICK else ''}/s{SEED}")
OUT.mkdir(parents=True, exist_ok=True)
EPISODES = 2 if QUICK else 20
Q = dict(dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1, windows_per_epoch=512) if QUICK else {}
TERRAINS = terrains_for(ENV)  # the flat env, then its terrains (the robustness experiment's list)

name = f"h{HORIZON}c{CURRICULUM}"
demos = load_demos(ENV, demo_indices(50, SEED, n_shipped(ENV, "stochastic")), "stochastic")
obs_space, act_space, dt = env_spaces(ENV)
t = time.perf_counter()
base = RMBIL(
    demos,
    observation_space=obs_space,
    action_space=act_space,
    rng=np.random.default_rng(SEED),
    preset="default",
    sample_period=dt,
    **Q,
)
base.train_dynamics(progress_bar=False)
base = base.with_settings(horizon=HORIZON, horizon_curriculum=CURRICULUM)  # the same random stream
base.train_controller(progress_bar=False)
model = base.with_settings(rng=np.random.default_rng(SEED + 1))
model.train_robust(progress_bar=False)
model.train_generator(progress_bar=False)
fit_s = time.perf_counter() - t
model.save(OUT / f"{name}.zip", overwrite=True)
phases = [dict(phase=r.phase, epochs=r.epochs, loss=r.loss, seconds=r.seconds) for r in model.history]
rec = dict(horizon=HORIZON, horizon_curriculum=CURRICULUM, seed=SEED, fit_seconds=fit_s, phases=phases, terrains={})
for terrain in TERRAINS:
    flat = terrain == ENV
    out = M.evaluate_episodes(
        model.policy, terrain, EPISODES, eval_seed(TUNE_EVAL_SEED, SEED), ignore_termination=not flat, max_episode_steps=1000
    )
    rec["terrains"][terrain] = dict(mean=float(np.mean(out["returns"])), **out)
(OUT / f"{name}.json").write_text(json.dumps(rec, indent=1))
print(name, round(fit_s), {k.split("/")[-1]: round(v["mean"]) for k, v in rec["terrains"].items()}, flush=True)
