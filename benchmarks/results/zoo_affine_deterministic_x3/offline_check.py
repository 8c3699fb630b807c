"""Does the offline check (the policy rolled out in its own Neural ODE) order the two structures as the env does?

Run from the repository root with ``PYTHONPATH=.``, with the fits of this run and of ``zoo_default_offline_check``.
"""

import torch

from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from sb3_rmbil import RMBIL, RMBILEnsemble
from sb3_rmbil.diagnostics import model_rollout

torch.set_num_threads(1)
R = "benchmarks/results"
FITS = {
    (0, "affine"): f"{R}/zoo_affine_deterministic_x3/fits/Pendulum-v1/rmbil/n10_s0/rmbil.zip",
    (103, "affine"): f"{R}/zoo_affine_deterministic_x3/fits/Pendulum-v1/rmbil/n10_s103/rmbil.zip",
    (0, "default"): f"{R}/zoo_default_offline_check/fits/Pendulum-v1/rmbil/n10_s0/rmbil.zip",
    (103, "default"): f"{R}/zoo_default_offline_check/fits/Pendulum-v1/rmbil/n10_s103/rmbil.zip",
}
for (seed, kind), path in FITS.items():
    demos = load_demos("Pendulum-v1", demo_indices(10, seed, n_shipped("Pendulum-v1", "deterministic")), "deterministic")
    models = RMBILEnsemble.load(path).members if kind == "affine" else [RMBIL.load(path)]
    for i, m in enumerate(models):
        out = model_rollout(m, demos, steps=200)
        print(seed, kind, i, {k: round(v, 4) for k, v in out.items()}, flush=True)
