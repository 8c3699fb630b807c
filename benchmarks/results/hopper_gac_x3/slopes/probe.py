"""Why every policy falls on the Hopper slopes: the observed torso height (this run's README, "The slopes").

Run from the repository root, one torch thread, with this run's 50-demonstration fits in ``../fits`` (not
committed; ``python -m benchmarks.run ... --name hopper_gac_x3`` re-fits them)::

    python benchmarks/results/hopper_gac_x3/slopes/probe.py

``obs[0]`` of Hopper-v4 is the torso's absolute height, and uphill it grows with the distance walked. Each of the
three 3-fit ensembles (``rmbil``, the harness's ``"error"`` loop at 0.1) and the expert are rated on each terrain
twice: with the env's own observation, and with ``height_obs_relative_to_ground=True`` (the height above the ground
under the torso). 20 episodes of 1000 steps with falls ignored, the robustness stream's first 20 reset seeds of
each training seed (``eval_seed(ROBUST_EVAL_SEED, seed)``; the expert takes seed 0's). Writes ``probe.json`` and
prints one line per rating: mean return, share of episodes without a fall, mean distance walked.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.seeds import ROBUST_EVAL_SEED, eval_seed
from sb3_rmbil import experts

FOLDER = Path(__file__).resolve().parent
FITS = FOLDER.parent / "fits" / "Hopper-v4" / "rmbil"
TERRAINS = ["sb3_rmbil/HopperSlope05-v0", "sb3_rmbil/HopperSlope10-v0", "sb3_rmbil/HopperUneven-v0"]
EPISODES = 20


def rate(policy, terrain: str, seed: int, relative: bool) -> dict[str, float]:
    out = M.evaluate_episodes(
        policy,
        terrain,
        EPISODES,
        eval_seed(ROBUST_EVAL_SEED, seed),
        ignore_termination=True,
        max_episode_steps=1000,
        env_kwargs=dict(height_obs_relative_to_ground=relative),
    )
    return dict(
        mean_return=float(np.mean(out["returns"])),
        no_fall=1.0 - float(np.mean(out["falls"])),
        distance=float(np.mean(out["distances"])),
    )


def main() -> None:
    torch.set_num_threads(1)
    policies = {"expert": (experts.load("Hopper-v4"), 0)}
    for seed in (0, 1, 2):
        folder = FITS / f"n50_s{seed}"
        info = json.loads((folder / "fit.json").read_text())
        policies[f"rmbil s{seed}"] = (M.get_method("rmbil").load(folder, "Hopper-v4", info["settings"]).policy, seed)
    rows = []
    for terrain in TERRAINS:
        for name, (policy, seed) in policies.items():
            for relative in (False, True):
                row = dict(terrain=terrain, policy=name, relative_height=relative, **rate(policy, terrain, seed, relative))
                rows.append(row)
                print(json.dumps(row), flush=True)
    (FOLDER / "probe.json").write_text(json.dumps(dict(episodes=EPISODES, rows=rows), indent=1))


if __name__ == "__main__":
    main()
