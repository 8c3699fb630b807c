import numpy as np
import torch

from sb3_rmbil import RMBIL

torch.set_num_threads(1)
m = RMBIL.load("/tmp/swing/swing_s0/fits/Pendulum-v1/rmbil/n10_s0/rmbil.zip")
rng = np.random.default_rng(1)
for lo, hi, name in [(0, 0.5, "top"), (0.5, 2.0, "mid"), (2.0, np.pi, "bottom")]:
    th = rng.uniform(lo, hi, 3000) * rng.choice([-1, 1], 3000)
    w = rng.uniform(-4, 4, 3000)
    obs = torch.as_tensor(np.stack([np.cos(th), np.sin(th), w], 1), dtype=torch.float32)
    with torch.no_grad():
        x = m.obs_normalizer(obs)
        nx = [
            m.obs_normalizer.inverse(m.dynamics.step(x, m.act_normalizer(torch.full((3000, 1), u)), m.sample_period)).numpy()
            for u in (-1.0, 1.0)
        ]
    s = (nx[1][:, 2] - nx[0][:, 2]) / 2
    print(name, f"dw/du mean {s.mean():.4f} std {s.std():.4f} (truth 0.15)")
