"""Fit the harness's one-fit RMBIL default on deterministic Pendulum-v1 demos for a seed; save it; rate it on the
tuning stream (seed >= 100) or the evaluation stream (seed < 100)."""

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from benchmarks.seeds import DEMOS_EVAL_SEED, TUNE_EVAL_SEED, eval_seed

torch.set_num_threads(1)
ENV = "Pendulum-v1"
seed = int(sys.argv[1])
out = Path("/tmp/logs56/fits") / f"s{seed}"
out.mkdir(parents=True, exist_ok=True)
idx = demo_indices(10, seed, n_shipped(ENV, "deterministic"))
learner = M.make_learner("rmbil", n_members=1, eval_gains=[0.1])
t = time.perf_counter()
info = learner.fit(load_demos(ENV, idx, "deterministic"), ENV, seed, progress_bar=False)
learner.save(out)
stream = TUNE_EVAL_SEED if seed >= 100 else DEMOS_EVAL_SEED
r = M.evaluate_episodes(learner.policy, ENV, 50, eval_seed(stream, seed))["returns"]
json.dump(
    dict(seed=seed, fit_seconds=time.perf_counter() - t, mean_return=float(np.mean(r)), returns=r),
    open(out / "rate.json", "w"),
)
print(seed, np.mean(r), flush=True)
