"""Gymnasium environments shipped with sb3_rmbil (the paper's disturbance terrains), and the envs' position dims.

The six ``sb3_rmbil/*`` IDs of Lin et al. (ICRA 2021), Table "Robustness Environments Setting" / appendix C.3, are
registered by :func:`register_envs`, which Gymnasium runs at ``import gymnasium`` through the ``gymnasium.envs``
entry point (key ``__root__``, so the IDs keep their own ``sb3_rmbil/`` namespace), and which ``import sb3_rmbil``
runs too.  This module stays light on purpose: the env classes live in :mod:`sb3_rmbil.envs.terrain`, which is only
imported by ``gym.make`` (or by accessing one of its names here).
"""

from __future__ import annotations

from typing import Any

from sb3_rmbil.registry import Registry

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

#: Indices of the observation's position dims, per env (what ``RMBILPolicy.position_dims`` and the ``"kinematic"``
#: outer loop need): gymnasium's v4 MuJoCo locomotion envs observe ``qpos[1:]`` (the x position left out) then
#: ``qvel``; InvertedPendulum ``qpos, qvel``; InvertedDoublePendulum ``x, sin(theta), cos(theta)``, then velocities
#: and constraint forces; Pendulum-v1 ``cos(theta), sin(theta), theta_dot``; MountainCar ``position, velocity``; a
#: PointMaze's flat state (``sb3_rmbil.goals``) ``x, y, v_x, v_y`` then the goal.
POSITION_DIMS: Registry[tuple[int, ...]] = Registry(
    "env layout",
    {
        "Hopper-v4": tuple(range(5)),
        "Walker2d-v4": tuple(range(8)),
        "HalfCheetah-v4": tuple(range(8)),
        "InvertedPendulum-v4": (0, 1),
        "InvertedDoublePendulum-v4": tuple(range(5)),
        "Pendulum-v1": (0, 1),
        "MountainCarContinuous-v0": (0,),
        "PointMaze_UMaze-v3": (0, 1),
        "PointMaze_Medium-v3": (0, 1),
    },
)


def position_dims(env_id: str) -> tuple[int, ...]:
    """The observation's position dims of ``env_id`` (:data:`POSITION_DIMS`; a terrain ID has its base env's).

    Raises:
        ValueError: For an env whose layout is not listed: set ``policy.position_dims`` by hand there.
    """
    base = f"{TERRAIN_ENV_IDS[env_id]['base_env']}-v4" if env_id in TERRAIN_ENV_IDS else env_id
    if base not in POSITION_DIMS:
        raise ValueError(
            f"The position dims of {env_id!r} are not listed (known: {sorted(POSITION_DIMS)}): set "
            "policy.position_dims to the observation indices that are positions yourself."
        )
    return POSITION_DIMS[base]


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

__all__ = [
    "ENTRY_POINT",
    "MAX_EPISODE_STEPS",
    "POSITION_DIMS",
    "TERRAIN_ENV_IDS",
    "position_dims",
    "register_envs",
    *_TERRAIN_NAMES,
]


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
