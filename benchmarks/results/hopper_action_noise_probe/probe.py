"""A probe: does noise on the action the Neural ODE integrates (``noise_target="action"``) in phase 3 make RMBIL walk
Hopper's terrains better?

One tuning seed, 50 demonstrations, the protocol of ``../hopper_worlds_probe``: phases 1-2 once with ``rng`` = the
seed, then per variant phase 3 and the CVAE from ``with_settings(rng=seed + 1, ...)``, 20 episodes of the tuning
stream per terrain. ``default`` is the control (the default preset's ``sigma_x`` 0.01 on the state). A variant whose
JSON exists is skipped, so a stopped run resumes by cell. ``QUICK=1`` runs a smoke test (one epoch a phase, 2
episodes). Run it from the repository root with ``PYTHONPATH=.``; the README beside it has the results.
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
VARIANTS = {
    "default": {},
    "act0.3": dict(sigma_x=0.3, noise_target="action"),
    "act1.0": dict(sigma_x=1.0, noise_target="action"),
}
ORDER = sys.argv[2].split(",") if len(sys.argv) > 2 else list(VARIANTS)
QUICK = bool(os.environ.get("QUICK"))
OUT = Path(os.environ.get("OUT", f"/tmp/action_probe{'_quick' if QUICK else ''}")) / f"s{SEED}"
OUT.mkdir(parents=True, exist_ok=True)
EPISODES = 2 if QUICK else 20
Q = dict(dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1, windows_per_epoch=512) if QUICK else {}
TERRAINS = terrains_for(ENV)  # the flat env, then its terrains (the robustness experiment's list)

todo = [name for name in ORDER if not (OUT / f"{name}.json").exists()]
if todo:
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
    base.train_controller(progress_bar=False)
    base_s = time.perf_counter() - t
for name in todo:
    t = time.perf_counter()
    model = base.with_settings(rng=np.random.default_rng(SEED + 1), **VARIANTS[name])
    model.train_robust(progress_bar=False)
    model.train_generator(progress_bar=False)
    fit_s = time.perf_counter() - t
    model.save(OUT / f"{name}.zip", overwrite=True)
    phases = [dict(phase=r.phase, epochs=r.epochs, loss=r.loss, seconds=r.seconds) for r in model.history]
    rec = dict(variant=name, settings=VARIANTS[name], seed=SEED, phases_1_2_seconds=base_s, phase_3_cvae_seconds=fit_s)
    rec.update(phases=phases, terrains={})
    for terrain in TERRAINS:
        flat = terrain == ENV
        out = M.evaluate_episodes(
            model.policy,
            terrain,
            EPISODES,
            eval_seed(TUNE_EVAL_SEED, SEED),
            ignore_termination=not flat,
            max_episode_steps=1000,
        )
        rec["terrains"][terrain] = dict(mean=float(np.mean(out["returns"])), **out)
    (OUT / f"{name}.json").write_text(json.dumps(rec, indent=1))
    print(name, round(fit_s), {k.split("/")[-1]: round(v["mean"]) for k, v in rec["terrains"].items()}, flush=True)
