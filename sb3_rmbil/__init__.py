"""sb3_rmbil: Robust Model-Based Imitation Learning using Neural ODE (Lin et al., ICRA 2021).

The public surface is :class:`~sb3_rmbil.rmbil.RMBIL`; see the README for a tour.
"""

from sb3_rmbil.envs import register_envs
from sb3_rmbil.version import __version__

register_envs()

__all__ = ["__version__", "register_envs"]
