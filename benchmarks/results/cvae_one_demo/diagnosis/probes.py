"""Where a failing one-demonstration CVAE draw goes wrong (issue #15, target 3; this folder's README, "Diagnosis").

Run from the repository root, one torch thread, after the base fits of ``../README.md`` exist::

    python benchmarks/results/cvae_one_demo/diagnosis/probes.py draw 100 2       # seed 100, draw 2: one JSON file
    python benchmarks/results/cvae_one_demo/diagnosis/probes.py compare 100 0 2  # draws 0 and 2 along both real paths
    python benchmarks/results/cvae_one_demo/diagnosis/probes.py kernel delta 0.3 # a kernel reference on seeds 100-102
    python benchmarks/results/cvae_one_demo/diagnosis/probes.py oracle           # an oracle reference on seeds 100-102

``draw`` re-trains the CVAE of ``generator_tuning --draw d`` on the seed's base fit (the cell's loss and action R^2
repeat), keeps the model (``../fits/draws/``, not committed) and writes ``draw_s<seed>_d<draw>.json`` here:

* ``in_model_heldout``: :func:`sb3_rmbil.diagnostics.model_rollout` from 30 held-out demonstrations' first states,
  300 steps, the training demonstration as the support;
* ``perturbed_<s>``: in the fit's Neural ODE, the policy from every tenth training state plus Gaussian noise of
  ``s`` (normalized units), 200 steps: mean and last distance to the nearest training state, and the share of
  rollouts that never go farther than 1;
* ``real``: six episodes of the tuning stream: normalized return, length, first step farther than 1 from the
  training states, mean distance.

``compare`` rolls each of two kept draws out in the real env (tuning stream, episode 3) and prints, along each path,
the distance to the data and how far the two CVAEs' references and the two policies' actions are apart.

``kernel`` replaces the CVAE with a kernel-weighted demonstrated step (``delta``: ``x + sum_i w_i (x'_i - x_i)``)
or next state (``target``: ``sum_i w_i x'_i``), with softmax weights over the 16 nearest training states of
bandwidth ``h`` (normalized units), and rates it as a ``generator_tuning`` cell (50 episodes).

``oracle`` (a later session) replaces the CVAE with the fit's own Neural ODE one sample ahead under the shipped
TRPO expert's deterministic action, ``x_r = f_theta(x, u_e(x))``, and rates it the same way: how well the frozen
controller and the learned model do when the reference is right.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from benchmarks.ablations.generator_tuning import base_model, cell_demos, offline_scores, with_fresh_generator
from benchmarks.ablations.goal_tuning import rate
from benchmarks.methods.policies import flat_part
from benchmarks.seeds import TUNE_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL, diagnostics, experts
from sb3_rmbil import demos as D

ENV = "Hopper-v4"
FOLDER = Path(__file__).resolve().parent
RUN = FOLDER.parent
MODELS = RUN / "fits" / "draws"
BASE_SETTINGS = {"n_members": 1, "eval_gains": [0.1]}


def _real_path(model: RMBIL, reset_seed: int) -> tuple[list[np.ndarray], float]:
    """States and return of one real episode of ``model``'s deterministic policy."""
    env = gym.make(ENV)
    obs, _ = env.reset(seed=reset_seed)
    states, total = [obs], 0.0
    while True:
        obs, reward, terminated, truncated, _ = env.step(model.policy.predict(obs, deterministic=True)[0])
        states.append(obs)
        total += reward
        if terminated or truncated:
            env.close()
            return states, total


@torch.no_grad()
def draw(seed: int, d: int) -> dict:
    trajs, held = cell_demos(ENV, 1, seed)
    base, _ = base_model(RUN, ENV, 1, seed, trajs, BASE_SETTINGS)
    model = with_fresh_generator(base, {}, seed, d)
    with torch.enable_grad():
        phase = model.train_generator(progress_bar=False)
    MODELS.mkdir(parents=True, exist_ok=True)
    model.save(MODELS / f"s{seed}_d{d}.zip")
    out = dict(seed=seed, draw=d, loss=phase.loss, **offline_scores(model, held))
    out["in_model_heldout"] = diagnostics.model_rollout(model, held, steps=300, support=trajs)
    cloud = model.obs_normalizer(torch.as_tensor(trajs[0].obs, dtype=torch.float32))
    bounds = model.normalized_action_bounds()
    gain = torch.as_tensor(np.asarray(model.policy.gain, np.float32))
    noise = torch.Generator().manual_seed(0)
    for scale in (0.1, 0.3, 0.6):
        x = cloud[::10] + scale * torch.randn(cloud[::10].shape, generator=noise)
        distances = []
        for _ in range(200):
            u = model.controller.track(x, model.generator.reference(x, deterministic=True), gain)
            x = model.dynamics.step(x, diagnostics.clamp_actions(u, bounds), model.sample_period)
            distances.append(torch.cdist(x, cloud).min(1).values)
        dist = torch.stack(distances, 1)
        out[f"perturbed_{scale}"] = dict(
            mean=dist.mean().item(), final=dist[:, -1].mean().item(), share_on=(dist.max(1).values < 1).float().mean().item()
        )
    episodes = []
    for ep in range(6):
        states, total = _real_path(model, eval_seed(TUNE_EVAL_SEED, seed) + ep)
        dist = torch.cdist(model.obs_normalizer(torch.as_tensor(np.asarray(states), dtype=torch.float32)), cloud).min(1).values
        off = torch.nonzero(dist > 1.0)
        episodes.append(
            dict(
                normalized=float(D.normalize_return(ENV, np.asarray([total]))[0]),
                length=len(states) - 1,
                first_off=int(off[0]) if len(off) else len(states) - 1,
                distance_mean=dist.mean().item(),
            )
        )
    out["real"] = episodes
    (FOLDER / f"draw_s{seed}_d{d}.json").write_text(json.dumps(out, indent=1))
    return out


@torch.no_grad()
def compare(seed: int, good: int, bad: int) -> None:
    trajs, _ = cell_demos(ENV, 1, seed)
    models = {name: RMBIL.load(MODELS / f"s{seed}_d{d}.zip") for name, d in (("good", good), ("bad", bad))}
    norm = models["good"].obs_normalizer
    cloud = norm(torch.as_tensor(trajs[0].obs, dtype=torch.float32))
    policies = {name: flat_part(m.policy) for name, m in models.items()}
    for who, model in models.items():
        states, _ = _real_path(model, eval_seed(TUNE_EVAL_SEED, seed) + 3)
        obs = torch.as_tensor(np.asarray(states[:-1]), dtype=torch.float32)
        x = norm(obs)
        refs = {n: m.generator.reference(x) for n, m in models.items()}
        acts = {n: p(obs, deterministic=True) for n, p in policies.items()}
        dist = torch.cdist(x, cloud).min(1).values
        ref_gap = (refs["good"] - refs["bad"]).norm(dim=1)
        act_gap = (acts["good"] - acts["bad"]).abs().max(dim=1).values
        print(f"{who} draw's path: {len(obs)} steps")
        for t in list(range(0, len(obs), max(1, len(obs) // 12))) + [len(obs) - 1]:
            print(f"  t {t:4d}  distance {dist[t]:.2f}  |ref gap| {ref_gap[t]:.3f}  max |action gap| {act_gap[t]:.3f}")
        print(f"  mean: distance {dist.mean():.2f}  |ref gap| {ref_gap.mean():.3f}  max |action gap| {act_gap.mean():.3f}")


class KernelReference(torch.nn.Module):
    """A reference from the demonstrated steps of the nearest training states (see the module docstring)."""

    def __init__(self, x: torch.Tensor, x_next: torch.Tensor, bandwidth: float, mode: str, k: int = 16) -> None:
        super().__init__()
        self.x, self.x_next, self.bandwidth, self.mode, self.k = x, x_next, bandwidth, mode, k

    def reference(self, c: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        scores, idx = torch.topk(-torch.cdist(c, self.x) ** 2, self.k, dim=-1)
        w = torch.softmax(scores / self.bandwidth**2, dim=-1).unsqueeze(-1)
        if self.mode == "delta":
            return c + (w * (self.x_next - self.x)[idx]).sum(-2)
        return (w * self.x_next[idx]).sum(-2)


def kernel(mode: str, bandwidth: float) -> None:
    scores = {}
    for seed in (100, 101, 102):
        trajs, _ = cell_demos(ENV, 1, seed)
        model, _ = base_model(RUN, ENV, 1, seed, trajs, BASE_SETTINGS)
        x = model.obs_normalizer(torch.as_tensor(trajs[0].obs, dtype=torch.float32))
        model.generator = flat_part(model.policy).generator = KernelReference(x[:-1], x[1:], bandwidth, mode)
        rated = rate(model.policy, ENV, 50, seed)
        scores[seed] = float(np.mean(D.normalize_return(ENV, np.asarray(rated["returns"]))))
        print(mode, bandwidth, seed, f"{scores[seed]:.3f}", flush=True)
    print(mode, bandwidth, "mean", f"{np.mean(list(scores.values())):.3f}")


class OracleReference(torch.nn.Module):
    """``x_r = f_theta(x, u_e(x))``: the fit's Neural ODE one sample ahead under the expert's deterministic action."""

    def __init__(self, model: RMBIL) -> None:
        super().__init__()
        self.model, self.expert = model, experts.load(ENV)

    def reference(self, c: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        raw = self.model.obs_normalizer.inverse(c).numpy()
        u = torch.as_tensor(self.expert.predict(raw, deterministic=True)[0], dtype=torch.float32)
        return self.model.dynamics.step(c, self.model.act_normalizer(u), self.model.sample_period)


def oracle() -> None:
    scores = {}
    for seed in (100, 101, 102):
        trajs, _ = cell_demos(ENV, 1, seed)
        model, _ = base_model(RUN, ENV, 1, seed, trajs, BASE_SETTINGS)
        model.generator = flat_part(model.policy).generator = OracleReference(model)
        with torch.no_grad():
            rated = rate(model.policy, ENV, 50, seed)
        scores[seed] = float(np.mean(D.normalize_return(ENV, np.asarray(rated["returns"]))))
        print("oracle", seed, f"{scores[seed]:.3f}", flush=True)
    print("oracle mean", f"{np.mean(list(scores.values())):.3f}")


if __name__ == "__main__":
    torch.set_num_threads(1)
    what, args = sys.argv[1], sys.argv[2:]
    if what == "draw":
        print(json.dumps(draw(int(args[0]), int(args[1])), indent=1))
    elif what == "compare":
        compare(*(int(a) for a in args))
    elif what == "kernel":
        kernel(args[0], float(args[1]))
    elif what == "oracle":
        oracle()
    else:
        raise SystemExit(f"unknown probe {what!r}: draw, compare, kernel or oracle")
