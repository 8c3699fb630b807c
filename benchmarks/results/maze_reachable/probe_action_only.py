"""The reachable generator trained on its action term alone (no reconstruction through the model, no
``generator_action_consistency``): is its miss on PointMaze_Medium the loss's or the action network's?

It loads this folder's base fit of the seed (made by ``generator_tuning``), trains a fresh reachable generator as
``generator_tuning``'s ``reach`` cell does (same initial weights and batches) but with the loss reduced to the squared
error of ``a_psi(x)`` to the demonstrated action, and prints one JSON line: the cell's offline scores and its
success rate on the 50 episodes of the tuning stream (outputs in ``probes.txt``).

    PYTHONPATH=. python benchmarks/results/maze_reachable/probe_action_only.py PointMaze_Medium-v3 100
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from benchmarks.ablations import generator_tuning as G
from benchmarks.ablations.goal_tuning import learner_settings, rate

if __name__ == "__main__":
    env_id, seed = sys.argv[1], int(sys.argv[2])
    demos, held = G.cell_demos(env_id, 20, seed)
    base, _ = G.base_model(Path(__file__).parent, env_id, 20, seed, demos, learner_settings("rmbil", []))
    model = G.with_fresh_generator(base, {"generator_kind": "reachable", "generator_action_consistency": 0.0}, seed)
    full_loss = model.generator.loss

    def action_only(x, c, kl_weight=1.0, actions=None):
        _, recon, action_error = full_loss(x, c, kl_weight, actions)
        return action_error, recon, action_error

    model.generator.loss = action_only
    phase = model.train_generator(progress_bar=False)
    out = rate(model.policy, env_id, 50, seed)
    print(
        json.dumps(
            dict(env_id=env_id, seed=seed, epochs=phase.epochs, seconds=round(phase.seconds), **G.offline_scores(model, held))
            | dict(success_rate=float(np.mean(out["successes"])))
        )
    )
