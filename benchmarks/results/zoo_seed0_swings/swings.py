"""Seed 0 of the deterministic swing-up, episode by episode: how long RMBIL and the expert take to bring the pendulum
up, and how many swings that takes, on the 50 episodes of the harness's evaluation stream for seed 0.

The RMBIL fit is the harness's one-fit default cell (``zoo_gac_mbil``'s RMBIL fit, made again; the README beside
this script has the command). The expert is the zoo's analytic swing-up, deterministic. Both run through
``benchmarks.methods.evaluate_episodes``, whose starts do not depend on the policy, so episode ``j`` starts alike for
both. "Up" is the first step with ``|theta| < 0.5``; a swing is a sign change of ``theta_dot`` before it; "leaves"
is the first later step with ``|theta| >= 0.5`` again (200: never). Run from the repository root:
``PYTHONPATH=. python benchmarks/results/zoo_seed0_swings/swings.py RUN``.
"""

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks import methods as M
from benchmarks.seeds import DEMOS_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL
from sb3_rmbil.zoo import make_expert

ENV, SEED, EPISODES = "Pendulum-v1", 0, 50
run = Path(sys.argv[1])


def trajectories(policy) -> tuple[list[float], list[np.ndarray]]:
    """Returns and per-episode ``(theta, theta_dot)`` arrays, in the order of the returns."""
    current, done_eps = defaultdict(list), []

    def record(local, _globals) -> None:
        i = local["i"]
        cos, sin, vel = local["observations"][i]
        current[i].append((np.arctan2(sin, cos), vel))
        if local["done"] and "episode" in local["info"]:
            done_eps.append(np.array(current.pop(i)))

    out = M.evaluate_episodes(policy, ENV, EPISODES, eval_seed(DEMOS_EVAL_SEED, SEED), callback=record)
    return out["returns"], done_eps


def up_swings_leaves(traj: np.ndarray) -> tuple[int, int, int]:
    theta, vel = traj[:, 0], traj[:, 1]
    near = np.abs(theta) < 0.5
    up = int(np.argmax(near)) if near.any() else len(theta)
    swings = int(np.sum(np.diff(np.sign(vel[: max(up, 1)])) != 0))
    off = np.flatnonzero(~near[up:])
    return up, swings, (up + int(off[0]) if off.size else len(theta))


model = RMBIL.load(run / "fits" / ENV / "rmbil" / f"n10_s{SEED}" / "rmbil.zip")
rows = {}
for name, policy in [("rmbil", model.policy), ("expert", make_expert(ENV))]:
    returns, trajs = trajectories(policy)
    up, swings, leaves = zip(*(up_swings_leaves(t) for t in trajs), strict=True)
    rows[name] = dict(returns=returns, up=list(up), swings=list(swings), leaves=list(leaves))
diff = np.array(rows["rmbil"]["returns"]) - np.array(rows["expert"]["returns"])
extra = np.array(rows["rmbil"]["swings"]) - np.array(rows["expert"]["swings"])
later = np.array(rows["rmbil"]["up"]) - np.array(rows["expert"]["up"])
summary = {}
for label, mask in [
    ("level (within 25)", np.abs(diff) <= 25),
    ("lose 100-150", (diff < -100) & (diff > -150)),
    ("lose more than 150", diff <= -150),
    ("other", (np.abs(diff) > 25) & (diff >= -100)),
]:
    summary[label] = dict(
        episodes=int(mask.sum()),
        extra_swings=sorted(extra[mask].tolist()),
        later_up_steps=sorted(later[mask].tolist()),
        rmbil_leaves_the_top_at=sorted(np.array(rows["rmbil"]["leaves"])[mask].tolist()),
    )
rows["summary"] = summary
(Path(__file__).parent / "swings.json").write_text(json.dumps(rows, indent=1))
print(json.dumps(summary))
