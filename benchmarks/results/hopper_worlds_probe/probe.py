"""A probe: does a controller trained through several Neural ODEs (``dynamics_members``) walk Hopper's terrains better?

One tuning seed, 50 demonstrations, the protocol of ``../hopper_slope_noise_probe`` (whose ``default`` row is the
control: the same seed, data, random streams and episodes): phases 1-2 with ``rng`` = the seed, then phase 3 and the
CVAE from ``with_settings(rng=seed + 1)``, 20 episodes of the tuning stream per terrain. ``QUICK=1`` runs a smoke test
(one epoch a phase, 2 episodes). Run it from the repository root with ``PYTHONPATH=.``; the README beside it has the
results.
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
MEMBERS = int(sys.argv[2]) if len(sys.argv) > 2 else 5
QUICK = bool(os.environ.get("QUICK"))
OUT = Path(f"/tmp/worlds_probe{'_quick' if QUICK else ''}/s{SEED}")
OUT.mkdir(parents=True, exist_ok=True)
EPISODES = 2 if QUICK else 20
Q = dict(dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1, windows_per_epoch=512) if QUICK else {}
TERRAINS = terrains_for(ENV)  # the flat env, then its terrains (the robustness experiment's list)

path = OUT / f"dm{MEMBERS}.json"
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
    dynamics_members=MEMBERS,
    **Q,
)
base.train_dynamics(progress_bar=False)
base.train_controller(progress_bar=False)
model = base.with_settings(rng=np.random.default_rng(SEED + 1))
model.train_robust(progress_bar=False)
model.train_generator(progress_bar=False)
fit_s = time.perf_counter() - t
model.save(OUT / f"dm{MEMBERS}.zip", overwrite=True)
phases = [dict(phase=r.phase, epochs=r.epochs, loss=r.loss, seconds=r.seconds) for r in model.history]  # the copy keeps base's
rec = dict(members=MEMBERS, seed=SEED, fit_seconds=fit_s, phases=phases, terrains={})
for terrain in TERRAINS:
    flat = terrain == ENV
    out = M.evaluate_episodes(
        model.policy, terrain, EPISODES, eval_seed(TUNE_EVAL_SEED, SEED), ignore_termination=not flat, max_episode_steps=1000
    )
    rec["terrains"][terrain] = dict(mean=float(np.mean(out["returns"])), **out)
path.write_text(json.dumps(rec, indent=1))
print(MEMBERS, round(fit_s), {k.split("/")[-1]: round(v["mean"]) for k, v in rec["terrains"].items()}, flush=True)
