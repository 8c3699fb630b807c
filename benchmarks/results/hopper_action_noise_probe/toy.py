"""The test suite's input-affine system first: does phase 3 with action noise reject the disturbance of
``tests/test_noise_injection.py`` (40 % weaker actuators and a constant push through the input channel)?

One MBIL fit (the conftest's ``affine_mbil`` settings), then 15 more epochs per variant from the same weights: the
controller phase without noise (MBIL), phase 3 with noise on the action at 0.25 / 0.5 / 1.0, and phase 3 with the
test's state noise 0.25. Mean return over the test's 10 episodes, disturbed and undisturbed. Run from the repository
root with ``PYTHONPATH=.``.
"""

import numpy as np
import torch

from sb3_rmbil import RMBIL
from tests import input_affine
from tests.conftest import TOY
from tests.test_noise_injection import _DisturbedEnv, _mean_return

torch.set_num_threads(1)
env, disturbed = input_affine.InputAffineEnv(), _DisturbedEnv()
model = RMBIL(
    input_affine.demonstrations(n_episodes=12, seed=0),
    observation_space=env.observation_space,
    action_space=env.action_space,
    rng=np.random.default_rng(1),
    sample_period=input_affine.DT,
    device="cpu",
    **TOY,
)
model.train(progress_bar=False)
mbil = model.with_settings()
mbil.train_controller(15, progress_bar=False)
print("MBIL", round(_mean_return(mbil, disturbed), 1), round(_mean_return(mbil, env), 1))
for target, sigma in [("action", 0.25), ("action", 0.5), ("action", 1.0), ("state", 0.25)]:
    variant = model.with_settings(sigma_x=sigma, noise_mode="every_step", noise_target=target)
    variant.train_robust(15, progress_bar=False)
    print(target, sigma, round(_mean_return(variant, disturbed), 1), round(_mean_return(variant, env), 1))
