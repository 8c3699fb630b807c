"""A probe: does the generator's closed-loop refinement (``generator_closed_loop_epochs``) help or harm Hopper?

One tuning seed and one demonstration count, stochastic demonstrations. The control is a default fit: the one stored
at ``BASE/s<seed>/default.zip`` when it exists (``../hopper_action_noise_probe`` wrote them at 50 demonstrations),
else one fitted here as that probe fits it (phases 1-2 with ``rng`` = the seed, phase 3 and the CVAE from
``with_settings(rng=seed + 1)``) and saved there. Each variant is the control after
``with_settings(rng=seed + 2, **settings).train_generator_closed_loop()``, so it differs from the control only by the
refinement. Every fit is evaluated on 20 episodes of the seed's tuning stream per terrain: the flat env with its own
termination, the terrains with termination ignored. A variant whose JSON exists is skipped, so a stopped run resumes
by cell. ``QUICK=1`` runs a smoke test. Run from the repository root with ``PYTHONPATH=.``; the README beside it has
the results.

    python benchmarks/results/hopper_closed_loop/probe.py SEED DEMOS [VARIANT,...]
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
DEMOS = int(sys.argv[2]) if len(sys.argv) > 2 else 50
VARIANTS = {
    "default": {},
    "cl4": dict(generator_closed_loop_epochs=4),
    "cl4_s0.05": dict(generator_closed_loop_epochs=4, generator_closed_loop_sigma=0.05),
}
ORDER = sys.argv[3].split(",") if len(sys.argv) > 3 else list(VARIANTS)
QUICK = bool(os.environ.get("QUICK"))
OUT = Path(os.environ.get("OUT", f"/tmp/closed_loop_probe{'_quick' if QUICK else ''}")) / f"n{DEMOS}" / f"s{SEED}"
BASE = Path(os.environ.get("BASE", str(OUT.parent))) / f"s{SEED}" / "default.zip"
OUT.mkdir(parents=True, exist_ok=True)
EPISODES = 2 if QUICK else 20
Q = dict(dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1, windows_per_epoch=512) if QUICK else {}
TERRAINS = terrains_for(ENV)  # the flat env, then its terrains (the robustness experiment's list)


def evaluate(model: RMBIL, rec: dict) -> dict:
    rec["terrains"] = {}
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
    return rec


todo = [name for name in ORDER if not (OUT / f"{name}.json").exists()]
if todo:
    demos = load_demos(ENV, demo_indices(DEMOS, SEED, n_shipped(ENV, "stochastic")), "stochastic")
    obs_space, act_space, dt = env_spaces(ENV)
    t = time.perf_counter()
    if BASE.exists():
        base = RMBIL.load(BASE, demonstrations=demos)
        base_from = str(BASE)
    else:
        fit = RMBIL(
            demos,
            observation_space=obs_space,
            action_space=act_space,
            rng=np.random.default_rng(SEED),
            preset="default",
            sample_period=dt,
            **Q,
        )
        fit.train_dynamics(progress_bar=False)
        fit.train_controller(progress_bar=False)
        base = fit.with_settings(rng=np.random.default_rng(SEED + 1))
        base.train_robust(progress_bar=False)
        base.train_generator(progress_bar=False)
        BASE.parent.mkdir(parents=True, exist_ok=True)
        base.save(BASE, overwrite=False)
        base_from = "fitted here"
    base_s = time.perf_counter() - t
for name in todo:
    t = time.perf_counter()
    model = base
    if VARIANTS[name]:
        model = base.with_settings(rng=np.random.default_rng(SEED + 2), **VARIANTS[name])
        model.train_generator_closed_loop(progress_bar=False)
        model.save(OUT / f"{name}.zip", overwrite=True)
    fit_s = time.perf_counter() - t
    phases = [dict(phase=r.phase, epochs=r.epochs, loss=r.loss, seconds=r.seconds) for r in model.history]
    rec = dict(variant=name, settings=VARIANTS[name], seed=SEED, demos=DEMOS, base=base_from, base_seconds=base_s)
    rec.update(refinement_seconds=fit_s, phases=phases)
    evaluate(model, rec)
    (OUT / f"{name}.json").write_text(json.dumps(rec, indent=1))
    print(name, round(fit_s), {k.split("/")[-1]: round(v["mean"]) for k, v in rec["terrains"].items()}, flush=True)
