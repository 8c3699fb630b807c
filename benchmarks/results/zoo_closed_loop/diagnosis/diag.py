"""Seed 0 deterministic swing-up: which piece loses the top? Component swaps on the stored fit."""

import json

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.seeds import DEMOS_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL
from sb3_rmbil.zoo import make_expert

model = RMBIL.load("/tmp/swing/swing_s0/fits/Pendulum-v1/rmbil/n10_s0/rmbil.zip")
pol = model.policy
expert = make_expert("Pendulum-v1")
G, DT = 10.0, 0.05


def true_next(obs, u):
    th = np.arctan2(obs[:, 1], obs[:, 0])
    w = obs[:, 2]
    u = np.clip(u, -2, 2)
    w2 = np.clip(w + (1.5 * G * np.sin(th) + 3.0 * u) * DT, -8, 8)
    th2 = th + w2 * DT
    return np.stack([np.cos(th2), np.sin(th2), w2], 1)


def exp_mean(obs):
    with torch.no_grad():
        return expert.mean_action(torch.as_tensor(obs, dtype=torch.float32)).numpy()[:, 0]


def ctrl(obs, xr):
    with torch.no_grad():
        x = pol.obs_normalizer(torch.as_tensor(obs, dtype=torch.float32))
        r = pol.obs_normalizer(torch.as_tensor(xr, dtype=torch.float32))
        return pol.act_normalizer.inverse(pol.controller.track(x, r, pol._gain)).numpy()[:, 0]


def cvae_ref(obs):
    with torch.no_grad():
        return pol.reference(torch.as_tensor(obs, dtype=torch.float32)).numpy()


def invert(obs, xr):  # torque that brings true theta_dot closest to the reference's
    th = np.arctan2(obs[:, 1], obs[:, 0])
    w = obs[:, 2]
    w_r = xr[:, 2]
    return (w_r - w - 1.5 * G * np.sin(th) * DT) / (3.0 * DT)


def rmbil_act(obs):
    return ctrl(obs, cvae_ref(obs))


class P:
    def __init__(self, f):
        self.f = f
        self.observation_space = pol.observation_space
        self.action_space = pol.action_space

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.clip(self.f(np.asarray(obs, dtype=np.float64)), -2, 2)[:, None].astype(np.float32), None


def near(o):
    return o[:, 0] > 0.85


variants = {
    "rmbil": rmbil_act,
    "expert": exp_mean,
    "oracle_ref(ctrl tracks true expert next)": lambda o: ctrl(o, true_next(o, exp_mean(o))),
    "cvae_ref+true inverse": lambda o: invert(o, cvae_ref(o)),
    "expert near top else rmbil": lambda o: np.where(near(o), exp_mean(o), rmbil_act(o)),
    "rmbil near top else expert": lambda o: np.where(near(o), rmbil_act(o), exp_mean(o)),
    "oracle_ref near top else rmbil": lambda o: np.where(near(o), ctrl(o, true_next(o, exp_mean(o))), rmbil_act(o)),
}
out = {}
for name, f in variants.items():
    r = M.evaluate_episodes(P(f), "Pendulum-v1", 50, eval_seed(DEMOS_EVAL_SEED, 0))["returns"]
    out[name] = r
    print(f"{name:45s} {np.mean(r):9.1f}", flush=True)
# the controller near the top: sensitivity and action error along RMBIL's upright states
rng = np.random.default_rng(0)
th = rng.uniform(-0.5, 0.5, 2000)
w = rng.uniform(-1.5, 1.5, 2000)
obs = np.stack([np.cos(th), np.sin(th), w], 1)
ue, ur = exp_mean(obs), rmbil_act(obs)
print("near top: corr(expert,rmbil)", np.corrcoef(ue, ur)[0, 1], "mean abs diff", np.abs(ue - ur).mean())
# linear fits u = a*th + b*w + c
A = np.stack([th, w, np.ones_like(th)], 1)
print("expert lin", np.linalg.lstsq(A, np.clip(ue, -2, 2), rcond=None)[0])
print("rmbil  lin", np.linalg.lstsq(A, np.clip(ur, -2, 2), rcond=None)[0])
# learned model: d theta_dot_next / du near top, vs truth 0.15
with torch.no_grad():
    x = pol.obs_normalizer(torch.as_tensor(obs, dtype=torch.float32))
    outs = []
    for u in (-1.0, 1.0):
        un = pol.act_normalizer(torch.full((len(obs), 1), u))
        nxt = pol.obs_normalizer.inverse(model.dynamics.step(x, un, model.sample_period)).numpy()
        outs.append(nxt)
    sens = (outs[1][:, 2] - outs[0][:, 2]) / 2
    print("model dw/du near top: mean", sens.mean(), "std", sens.std(), "truth", 3 * DT)
    # model's drift near top: w_next - w at u=0 vs truth
    un = pol.act_normalizer(torch.zeros((len(obs), 1)))
    nxt = pol.obs_normalizer.inverse(model.dynamics.step(x, un, model.sample_period)).numpy()
    tn = true_next(obs, np.zeros(len(obs)))
    print(
        "model drift err (w) at u=0: mean abs",
        np.abs(nxt[:, 2] - tn[:, 2]).mean(),
        "truth drift abs",
        np.abs(tn[:, 2] - w).mean(),
    )
    A2 = np.stack([th, w, np.ones_like(th)], 1)
    print(
        "model w_next-w ~ th,w,1:",
        np.linalg.lstsq(A2, nxt[:, 2] - w, rcond=None)[0],
        "truth",
        np.linalg.lstsq(A2, tn[:, 2] - w, rcond=None)[0],
    )
json.dump(out, open("/tmp/logs56/diag.json", "w"))
