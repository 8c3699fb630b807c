"""A probe: does noise of the size of a slope's height offset help Hopper on the slopes?

One tuning seed, 50 demonstrations; phases 1-2 once, then phase 3 and the CVAE per variant. ``QUICK=1`` runs a
smoke test (one epoch a phase, 2 episodes). Run it from the repository root with ``PYTHONPATH=.``; the README beside
it has the results.
"""

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from benchmarks.methods.evaluation import env_spaces
from benchmarks.seeds import TUNE_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL
from sb3_rmbil.controller import clamp_actions

torch.set_num_threads(1)
ENV = "Hopper-v4"
SEED = int(sys.argv[1]) if len(sys.argv) > 1 else 100
QUICK = bool(os.environ.get("QUICK"))
OUT = Path(f"/tmp/slope_probe{'_quick' if QUICK else ''}/s{SEED}")
OUT.mkdir(parents=True, exist_ok=True)
EPISODES = 2 if QUICK else 20
Q = dict(dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1, windows_per_epoch=512) if QUICK else {}
TERRAINS = ["Hopper-v4", "sb3_rmbil/HopperUneven-v0", "sb3_rmbil/HopperSlope05-v0", "sb3_rmbil/HopperSlope10-v0"]

demos = load_demos(ENV, demo_indices(50, SEED, n_shipped(ENV, "stochastic")), "stochastic")
obs_space, act_space, dt = env_spaces(ENV)
base_path = OUT / "base.zip"
if base_path.exists():
    base = RMBIL.load(base_path)
    base.set_demonstrations(demos)
else:
    base = RMBIL(
        demos,
        observation_space=obs_space,
        action_space=act_space,
        rng=np.random.default_rng(SEED),
        preset="default",
        sample_period=dt,
        **Q,
    )
    t = time.perf_counter()
    base.train_dynamics(progress_bar=False)
    base.train_controller(progress_bar=False)
    print("base", time.perf_counter() - t, flush=True)
    base.save(base_path)


def per_dim(rest, height):
    """A noise std per state dimension: ``height`` on the torso height, ``rest`` elsewhere."""
    s = torch.full((obs_space.shape[0],), rest)
    s[0] = height
    return s


def perturbed_gac(model, sigma):
    """The CVAE's action term on states with noise ``sigma`` (per dim) added: the deployed policy on a perturbed
    observation against the expert's action on the clean state."""

    def mse(batch, bounds):
        data = model._require_data()
        x = data.states[batch]
        x = x + sigma * torch.randn(x.shape, generator=model._torch_gen)
        u = model.controller.track(x, model.generator.reference(x, deterministic=True), model.config.gain)
        return torch.mean((clamp_actions(u, bounds) - data.actions[batch]) ** 2)

    model._policy_action_mse = mse


def variant(name, h_obs=None, h_gac=None, overrides=None):
    path = OUT / f"{name}.json"
    if path.exists():
        return json.loads(path.read_text())
    m = base.with_settings(rng=np.random.default_rng(SEED + 1), **(overrides or {}))
    t = time.perf_counter()
    if h_obs is not None:
        sig = per_dim(m.config.sigma_x, h_obs)
        m._goal_exempt = lambda std, sig=sig: sig
    m.train_robust(progress_bar=False)
    if h_gac is not None:
        perturbed_gac(m, per_dim(0.0, h_gac))
    m.__dict__.pop("_goal_exempt", None)
    m.train_generator(progress_bar=False)
    fit_s = time.perf_counter() - t
    rec = dict(name=name, h_obs=h_obs, h_gac=h_gac, overrides=overrides, fit_seconds=fit_s, terrains={})
    for terrain in TERRAINS:
        flat = terrain == ENV
        out = M.evaluate_episodes(
            m.policy, terrain, EPISODES, eval_seed(TUNE_EVAL_SEED, SEED), ignore_termination=not flat, max_episode_steps=1000
        )
        rec["terrains"][terrain] = dict(mean=float(np.mean(out["returns"])), **out)
    path.write_text(json.dumps(rec, indent=1))
    return rec


VARIANTS = {
    "default": {},
    "h_obs0.5": dict(h_obs=0.5, overrides=dict(noise_target="observation")),
    "h_gac0.5": dict(h_gac=0.5),
    "h_both0.5": dict(h_obs=0.5, h_gac=0.5, overrides=dict(noise_target="observation")),
}
names = sys.argv[2].split(",") if len(sys.argv) > 2 else list(VARIANTS)
for name in names:
    rec = variant(name, **VARIANTS[name])
    print(
        name, round(rec["fit_seconds"]), {k.split("/")[-1]: round(v["mean"]) for k, v in rec["terrains"].items()}, flush=True
    )
