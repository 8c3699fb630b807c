"""Three probes of why RMBIL's reference misses on the mazes, two offline and one in the env (issue #17; outputs in
``probes.txt``).

``latent``: the CVAE's KL per latent dimension on the fit's training and held-out demonstrations, and the step error
(per state dimension, in units of the demonstrated step's spread, 1 = predicting no step) with ``z = 0`` and with
the posterior mean. Equal errors and a zero KL say the latent carries nothing: the CVAE is a regression of the step.

``fit``: how well the step could be predicted at all, and how well RMBIL's and BC's policies fit the actions. The
floor is a least-squares fit of the demonstrated velocity step on ``[expert's mean action, velocity, 1]`` (the
expert's exploration noise is what it leaves). The policies' residuals are shares of the demonstrated actions'
variance, on the training demonstrations and on held-out ones; one BC policy (the harness's BC settings, one member)
is fitted on the same demonstrations.

    PYTHONPATH=. python benchmarks/results/maze_generator_shape/probes.py latent PointMaze_UMaze-v3 0 FIT
    PYTHONPATH=. python benchmarks/results/maze_generator_shape/probes.py fit PointMaze_UMaze-v3 0 FIT

``oracle`` (PointMaze's flat state ``[x, y, vx, vy, goal_x, goal_y]``): the fit's policy with its CVAE replaced by
an oracle reference, the fit's own Neural ODE stepped one sample from the current state under the expert's mean
action, rated on 50 episodes of the tuning stream of ``generator_tuning`` (the same stream as the tuning cells,
``TUNE_EVAL_SEED + 1000 * seed``). Success near 1 says the frozen controller tracking the fit's model can solve the
task, so the gap is the reference's.

    PYTHONPATH=. python benchmarks/results/maze_generator_shape/probes.py oracle PointMaze_UMaze-v3 101 FIT

``FIT`` is an RMBIL fit (or an ensemble, whose first member is used) trained on the demonstrations the harness picks
for that seed (20).
"""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.ablations.generator_tuning import cell_demos, state_pairs
from benchmarks.ablations.goal_tuning import rate
from benchmarks.methods.policies import flat_part
from sb3_rmbil import RMBIL, RMBILEnsemble, goal_tasks

KEYS = ("observation", "achieved_goal", "desired_goal")


def load(path: str, demos: list) -> RMBIL:
    try:
        return RMBIL.load(path, demonstrations=demos)
    except ValueError:  # an ensemble's file
        return RMBILEnsemble.load(path).members[0]


def latent(model: RMBIL, demos: list, held: list) -> None:
    g = model.generator
    for name, trajs in (("train", demos), ("held", held)):
        obs, nxt, _ = state_pairs(model, trajs)
        c, x = model.obs_normalizer(obs), model.obs_normalizer(nxt)
        with torch.no_grad():
            mu, logvar = g.encode(x, c)
            kl = 0.5 * (mu**2 + logvar.exp() - 1 - logvar).mean(0)
            print(f"{name}: KL per latent dim {kl.numpy().round(3)}")
            for label, pred in (("no step", c), ("z = 0  ", g.decode(torch.zeros_like(mu), c)), ("z = mu ", g.decode(mu, c))):
                print(f"  step error, {label} {(((x - pred) / g.step_scale) ** 2).mean(0).numpy().round(3)}")


def fit(model: RMBIL, demos: list, held: list, env_id: str, seed: int) -> None:
    expert = goal_tasks.make_expert(env_id)
    expert._setup(gym.make(env_id))
    bc = M.make_learner("bc", n_members=1)
    print(f"one BC policy fitted in {bc.fit(demos, env_id, seed, progress_bar=False)['fit_seconds']:.0f} s")
    for name, trajs in (("train", demos), ("held", held)):
        acts, means, dv, vel, obs = [], [], [], [], {k: [] for k in KEYS}
        for t in trajs:
            d, n = {k: np.asarray(t.obs.get(k)) for k in KEYS}, len(t.acts)
            acts.append(t.acts)
            means.append(np.stack([expert.mean_action({k: d[k][i] for k in KEYS}) for i in range(n)]))
            dv.append(d["observation"][1 : n + 1, 2:4] - d["observation"][:n, 2:4])
            vel.append(d["observation"][:n, 2:4])
            for k in KEYS:
                obs[k].append(d[k][:n])
        acts, means, dv, vel = map(np.concatenate, (acts, means, dv, vel))
        obs = {k: np.concatenate(v) for k, v in obs.items()}
        X = np.concatenate([means, vel, np.ones((len(vel), 1))], 1)
        res = dv - X @ np.linalg.lstsq(X, dv, rcond=None)[0]
        print(f"{name}: velocity step's share left by [expert's mean action, v, 1]: {(res.var(0) / dv.var(0)).round(3)}")
        noise = ((acts - means).var(0) / acts.var(0)).round(3)
        print(f"  expert's exploration noise, share of the actions' variance: {noise}")
        for label, policy in (("RMBIL", model.policy), ("BC", bc.policy)):
            pred = np.clip(policy.predict(obs, deterministic=True)[0], -1, 1)
            share, mse = ((acts - pred).var(0) / acts.var(0)).round(3), ((means - pred) ** 2).mean(0).round(4)
            print(f"  {label}: share of the actions' variance left {share}, MSE to the expert's mean {mse}")


class OracleReference(torch.nn.Module):
    """``x_r = f_theta(x, u_e(x))``: the fit's Neural ODE one sample ahead under the expert's mean action."""

    def __init__(self, model: RMBIL, expert: goal_tasks.ScriptedGoalExpert) -> None:
        super().__init__()
        self.model, self.expert = model, expert

    def reference(self, x: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        raw = self.model.obs_normalizer.inverse(x).double().numpy()
        means = [self.expert.mean_action({"observation": r[:4], "achieved_goal": r[:2], "desired_goal": r[4:6]}) for r in raw]
        u = self.model.act_normalizer(torch.as_tensor(np.stack(means), dtype=torch.float32))
        return self.model.dynamics.step(x, u, self.model.sample_period)


def oracle(model: RMBIL, env_id: str, seed: int) -> None:
    expert = goal_tasks.make_expert(env_id)
    expert._setup(gym.make(env_id))
    flat_part(model.policy).generator = OracleReference(model, expert)
    with torch.no_grad():
        out = rate(model.policy, env_id, 50, seed)
    print(f"oracle reference: success {np.mean(out['successes']):.2f} over {len(out['successes'])} episodes")


if __name__ == "__main__":
    probe, env_id, seed, path = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    demos, held = cell_demos(env_id, 20, seed)
    model = load(path, demos)
    torch.manual_seed(seed)
    if probe == "latent":
        latent(model, demos, held)
    elif probe == "fit":
        fit(model, demos, held, env_id, seed)
    else:
        oracle(model, env_id, seed)
