"""A probe: does the ensemble's per-dimension median action hold a cell whose mean action does not?

For each finished ensemble fit ``n<demos>_s*`` of a run's ``METHOD`` (``mbil`` unless named; ``rmbil`` works too),
it rates the ensemble with its mean clipped action (the library's) and with the per-dimension median of its
members' clipped actions, on the tuning stream (20 episodes, ``benchmarks.seeds.TUNE_EVAL_SEED``, never the
harness's evaluation stream). With three members the median is robust to one member that acts far from the other
two; with an even number it is the lower of the two middle actions (``torch.median``). Run it from the repository
root::

    PYTHONPATH=. python benchmarks/results/hopper_gac_x3_s3_5_mbil/probe_median.py RUN_FOLDER DEMOS [METHOD [ENV]]

It prints one JSON line per fit; the README beside it has the results.
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch

from benchmarks.ablations import stored_fits
from benchmarks.methods.evaluation import evaluate_returns
from benchmarks.seeds import TUNE_EVAL_SEED
from sb3_rmbil import RMBILEnsemble, demos
from sb3_rmbil.controller import clamp_actions
from sb3_rmbil.ensemble import RMBILEnsemblePolicy

torch.set_num_threads(1)
RUN = Path(sys.argv[1])
DEMOS = int(sys.argv[2])
METHOD = sys.argv[3] if len(sys.argv) > 3 else "mbil"
ENV = sys.argv[4] if len(sys.argv) > 4 else "Hopper-v4"
EPISODES = 20


class MedianPolicy(RMBILEnsemblePolicy):
    """The ensemble's policy with the per-dimension median of its members' clipped actions."""

    def _mean(self, actions: torch.Tensor) -> torch.Tensor:
        if self._clip:
            actions = clamp_actions(actions, (self._low, self._high))
        return actions.median(dim=0).values


def rate(policy) -> float:
    returns, _ = evaluate_returns(policy, ENV, EPISODES, TUNE_EVAL_SEED)
    return float(np.mean(demos.normalize_return(ENV, np.asarray(returns))))


for folder in stored_fits(RUN, ENV, DEMOS, METHOD).values():
    ensemble = RMBILEnsemble.load(folder / "rmbil.zip", device="cpu")
    row = dict(fit=folder.name, mean=rate(ensemble.policy), median=rate(MedianPolicy(ensemble.policy.members)))
    print(json.dumps(row), flush=True)
