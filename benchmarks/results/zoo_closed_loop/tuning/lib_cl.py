"""The library's generator_closed_loop phase on a stored fit (post hoc), rated on the seed's stream."""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks import methods as M
from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from benchmarks.seeds import DEMOS_EVAL_SEED, TUNE_EVAL_SEED, eval_seed
from sb3_rmbil import RMBIL

torch.set_num_threads(1)
p = argparse.ArgumentParser()
p.add_argument("seed", type=int)
p.add_argument("--fit")
p.add_argument("--epochs", type=int, default=2)
p.add_argument("--sigma", type=float, default=0.2)
p.add_argument("--name", required=True)
a = p.parse_args()
ENV = "Pendulum-v1"
trajs = load_demos(ENV, demo_indices(10, a.seed, n_shipped(ENV, "deterministic")), "deterministic")
model = RMBIL.load(Path(a.fit or f"/tmp/logs56/fits/s{a.seed}/rmbil.zip"), demonstrations=trajs)
model.config = dataclasses.replace(model.config, generator_closed_loop_epochs=a.epochs, generator_closed_loop_sigma=a.sigma)
stream = TUNE_EVAL_SEED if a.seed >= 100 else DEMOS_EVAL_SEED


def rate():
    return float(np.mean(M.evaluate_episodes(model.policy, ENV, 50, eval_seed(stream, a.seed))["returns"]))


def nz(r):
    return (r + 1145.84853776) / (1145.84853776 - 129.7819787)


t0 = time.perf_counter()
base = rate()
res = model.train_generator_closed_loop(progress_bar=False)
after = rate()
rec = dict(vars(a), base_norm=nz(base), after_norm=nz(after), phase=dataclasses.asdict(res), seconds=time.perf_counter() - t0)
out = Path("/tmp/logs56/lib") / a.name
out.mkdir(parents=True, exist_ok=True)
json.dump(rec, open(out / f"s{a.seed}.json", "w"), indent=1)
print(
    a.name, a.seed, f"base {nz(base):.3f} after {nz(after):.3f}", res.status, res.batches, f"{rec['seconds']:.0f}s", flush=True
)
