"""Gymnasium environments shipped with sb3_rmbil (the paper's disturbance terrains).

The six ``sb3_rmbil/*`` IDs of Lin et al. (ICRA 2021), Table "Robustness Environments Setting" / appendix C.3, are
registered by :func:`register_envs`, which Gymnasium runs at ``import gymnasium`` through the ``gymnasium.envs``
entry point (key ``__root__``, so the IDs keep their own ``sb3_rmbil/`` namespace), and which ``import sb3_rmbil``
runs too.  This module stays light on purpose: the env classes live in :mod:`sb3_rmbil.envs.terrain`, which is only
imported by ``gym.make`` (or by accessing one of its names here).
"""

from __future__ import annotations

from typing import Any

# No module-level ``import gymnasium`` here: ``import sb3_rmbil`` may be what first imports gymnasium, whose plugin
# loader then looks up ``sb3_rmbil.envs:register_envs`` while this module is still initialising.

ENTRY_POINT = "sb3_rmbil.envs.terrain:make_terrain_env"
MAX_EPISODE_STEPS = 1000  # as Hopper-v4 / Walker2d-v4

TERRAIN_ENV_IDS: dict[str, dict[str, Any]] = {
    "sb3_rmbil/HopperUneven-v0": {"base_env": "Hopper", "terrain": "uneven", "span": 1.0, "height_range": (0.0, 0.02)},
    "sb3_rmbil/HopperSlope05-v0": {"base_env": "Hopper", "terrain": "slope", "slope_deg": 0.5},
    "sb3_rmbil/HopperSlope10-v0": {"base_env": "Hopper", "terrain": "slope", "slope_deg": 1.0},
    "sb3_rmbil/Walker2dUneven-v0": {"base_env": "Walker2d", "terrain": "uneven", "span": 2.0, "height_range": (0.0, 0.02)},
    "sb3_rmbil/Walker2dSlope05-v0": {"base_env": "Walker2d", "terrain": "slope", "slope_deg": 0.5},
    "sb3_rmbil/Walker2dSlope10-v0": {"base_env": "Walker2d", "terrain": "slope", "slope_deg": 1.0},
}
"""The registered IDs and the :func:`~sb3_rmbil.envs.terrain.make_terrain_env` arguments they fix."""

_TERRAIN_NAMES = (
    "BASE_ENVS",
    "TERRAINS",
    "HopperTerrainEnv",
    "IgnoreTermination",
    "TerrainEnvMixin",
    "TerrainLayout",
    "Walker2dTerrainEnv",
    "make_terrain_env",
)

__all__ = ["ENTRY_POINT", "MAX_EPISODE_STEPS", "TERRAIN_ENV_IDS", "register_envs", *_TERRAIN_NAMES]


def register_envs() -> None:
    """Register the ``sb3_rmbil/*`` environment IDs with Gymnasium (idempotent: IDs already registered are skipped)."""
    from gymnasium.envs.registration import register, registry

    for env_id, kwargs in TERRAIN_ENV_IDS.items():
        if env_id in registry:
            continue
        register(id=env_id, entry_point=ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS, kwargs=dict(kwargs))


def __getattr__(name: str) -> Any:
    """Lazily exposes the names of :mod:`sb3_rmbil.envs.terrain` (keeps the plugin import at ``import gymnasium`` cheap)."""
    if name in _TERRAIN_NAMES:
        from sb3_rmbil.envs import terrain

        return getattr(terrain, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
