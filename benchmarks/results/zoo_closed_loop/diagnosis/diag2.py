"""Seed 0 (the stored default fit): the deployed policy's feedback near upright before and after the library's
closed-loop refinement (4 epochs), against the expert's; and the return on the evaluation stream."""

import dataclasses
import json

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from benchmarks.seeds import DEMOS_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL
from sb3_rmbil.zoo import make_expert

torch.set_num_threads(1)
ENV = "Pendulum-v1"
trajs = load_demos(ENV, demo_indices(10, 0, n_shipped(ENV, "deterministic")), "deterministic")
model = RMBIL.load(
    "/tmp/swing/swing_s0/fits/Pendulum-v1/rmbil/n10_s0/rmbil.zip", demonstrations=trajs, rng=np.random.default_rng(0)
)
expert = make_expert(ENV)
rng = np.random.default_rng(0)
th = rng.uniform(-0.5, 0.5, 2000)
w = rng.uniform(-1.5, 1.5, 2000)
obs = np.stack([np.cos(th), np.sin(th), w], 1).astype(np.float32)
A = np.stack([th, w, np.ones_like(th)], 1)


def nz(r):
    return (r + 1145.84853776) / (1145.84853776 - 129.7819787)


def feedback(policy):
    with torch.no_grad():
        u = (
            np.clip(policy._predict(torch.as_tensor(obs), deterministic=True).numpy()[:, 0], -2, 2)
            if hasattr(policy, "_predict")
            else None
        )
    return np.linalg.lstsq(A, u, rcond=None)[0][:2].round(2).tolist()


with torch.no_grad():
    ue = np.clip(expert.mean_action(torch.as_tensor(obs)).numpy()[:, 0], -2, 2)
out = {"expert_feedback_theta_omega": np.linalg.lstsq(A, ue, rcond=None)[0][:2].round(2).tolist()}
for label in ("before", "after"):
    if label == "after":
        model.config = dataclasses.replace(model.config, generator_closed_loop_epochs=4)
        model.train_generator_closed_loop(progress_bar=False)
    r = M.evaluate_episodes(model.policy, ENV, 50, eval_seed(DEMOS_EVAL_SEED, 0))["returns"]
    out[label] = dict(feedback_theta_omega=feedback(model.policy), normalized=round(nz(float(np.mean(r))), 3))
print(json.dumps(out))
json.dump(out, open("/tmp/logs56/diag2.json", "w"), indent=1)
