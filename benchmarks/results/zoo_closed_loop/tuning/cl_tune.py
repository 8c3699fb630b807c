"""Prototype: fine-tune a stored fit's CVAE decoder in closed loop through the frozen Neural ODE and controller."""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from benchmarks.seeds import DEMOS_EVAL_SEED, TUNE_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL
from sb3_rmbil.controller import clamp_actions

torch.set_num_threads(1)
p = argparse.ArgumentParser()
p.add_argument("seed", type=int)
p.add_argument("--fit")
p.add_argument("--sigma0", type=float, default=0.1)
p.add_argument("--sigma", type=float, default=0.0)
p.add_argument("--H", type=int, default=10)
p.add_argument("--epochs", type=int, default=20)
p.add_argument("--lr", type=float, default=1e-4)
p.add_argument("--cvae", type=float, default=1.0)
p.add_argument("--name", required=True)
a = p.parse_args()
ENV = "Pendulum-v1"
fit = Path(a.fit or f"/tmp/logs56/fits/s{a.seed}/rmbil.zip")
model = RMBIL.load(fit)
stream = TUNE_EVAL_SEED if a.seed >= 100 else DEMOS_EVAL_SEED


def rate():
    return float(np.mean(M.evaluate_episodes(model.policy, ENV, 50, eval_seed(stream, a.seed))["returns"]))


trajs = load_demos(ENV, demo_indices(10, a.seed, n_shipped(ENV, "deterministic")), "deterministic")
norm, anorm = model.obs_normalizer, model.act_normalizer
S = [norm(torch.as_tensor(np.asarray(t.obs, np.float32))) for t in trajs]
U = [anorm(torch.as_tensor(np.asarray(t.acts, np.float32))) for t in trajs]
W = torch.stack([s[i : i + a.H + 1] for s in S for i in range(len(s) - a.H)])
X, Xn, A = torch.cat([s[:-1] for s in S]), torch.cat([s[1:] for s in S]), torch.cat(U)
gen, ctrl, dyn = model.generator, model.controller, model.dynamics
for m in (ctrl, dyn):
    m.requires_grad_(False)
bounds = model.normalized_action_bounds()
gain = model.config.gain
dt = model.sample_period
cfg = model.config
g = torch.Generator().manual_seed(a.seed + 7)
opt = torch.optim.Adam(gen.parameters(), lr=a.lr)
t0 = time.perf_counter()
base = rate()
log = []
for _ep in range(a.epochs):
    perm = torch.randperm(len(W), generator=g)
    for b in perm.split(cfg.batch_size):
        w = W[b]
        x = w[:, 0] + a.sigma0 * torch.randn(w[:, 0].shape, generator=g)
        err = 0.0
        for k in range(a.H):
            if a.sigma > 0:
                x = x + a.sigma * torch.randn(x.shape, generator=g)
            u = clamp_actions(ctrl.track(x, gen.reference(x, deterministic=True), gain), bounds)
            x = dyn.step(x, u, dt)
            err = err + torch.mean((x - w[:, k + 1]) ** 2)
        loss = err / a.H
        if a.cvae > 0:
            pb = torch.randint(len(X), (cfg.batch_size,), generator=g)
            cv, _, _ = gen.loss(Xn[pb], X[pb], cfg.kl_weight, A[pb])
            ref = gen.reference(X[pb], deterministic=True)
            gac = torch.mean((clamp_actions(ctrl.track(X[pb], ref, gain), bounds) - A[pb]) ** 2)
            loss = loss + a.cvae * (cv + cfg.generator_action_consistency * gac)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(gen.parameters(), 10.0)
        opt.step()
    log.append(float(err / a.H))
after = rate()


def nz(r):
    return (r + 1145.84853776) / (1145.84853776 - 129.7819787)


rec = dict(
    vars(a), base=base, after=after, base_norm=nz(base), after_norm=nz(after), cl_err=log, seconds=time.perf_counter() - t0
)
out = Path("/tmp/logs56/cl") / a.name
out.mkdir(parents=True, exist_ok=True)
json.dump(rec, open(out / f"s{a.seed}.json", "w"), indent=1)
print(
    a.name,
    a.seed,
    f"base {nz(base):.3f} after {nz(after):.3f}",
    f"err {log[0]:.4f}->{log[-1]:.4f}",
    f"{rec['seconds']:.0f}s",
    flush=True,
)
