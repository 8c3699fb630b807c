"""Trains one member of a harness ensemble cell, exactly as the harness's RMBILEnsemble would, into the cell's work
folder, so that the harness resumes the cell from it instead of training that member (the same code path; checked by
the phase losses against hopper_gac_x3). Frozen as run in session 58:

    PYTHONPATH=. python benchmarks/results/hopper_default_x3/member_fit.py RUN_DIR Hopper-v4 1 2 1   # member 1 of seed 2
"""

import json
import os
import sys
from pathlib import Path

import numpy as np
import torch as th

from benchmarks import methods as M
from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from sb3_rmbil import RMBIL
from sb3_rmbil.training import quiet_logger

run, env_id, n_demos, seed, m = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
th.set_num_threads(1)
settings = json.loads((run / "methods" / "rmbil.json").read_text())
settings.pop("config", None)
learner = M.make_learner("rmbil", **settings)
member_seed = learner._member_seeds(seed)[m]
indices = demo_indices(n_demos, seed, n_shipped(env_id, "stochastic"))
trajs = load_demos(env_id, indices, "stochastic", None)
kwargs = learner._model_kwargs(env_id, seed, quiet_logger())
del kwargs["rng"]
member = RMBIL(trajs, rng=np.random.default_rng(member_seed), **kwargs)
member.learn(progress_bar=False)
work = run / "fits" / env_id / "rmbil" / f".n{n_demos}_s{seed}.work"
work.mkdir(parents=True, exist_ok=True)
final = work / f"member{m}_seed{member_seed}.zip"
tmp = member.save(work / f".tmp_member{m}.zip")
if final.exists():
    print("already there, keeping the harness's:", final)
else:
    os.replace(tmp, final)
    print("wrote", final, [(r.phase, r.loss) for r in member.history])
