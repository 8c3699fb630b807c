"""Disturbance terrains for Hopper-v4 and Walker2d-v4: the paper's ``UnevenEnv`` and ``SlopeEnv``.

Lin et al., "Robust Model-Based Imitation Learning using Neural ODE" (ICRA 2021) measure robustness on perturbed
versions of the flat MuJoCo locomotion tasks (Table "Robustness Environments Setting", appendix C.3):

* **UnevenEnv**: a series of boxes of fixed span along ``x`` whose heights are drawn uniformly from 0-20 mm
  (span 1 m for Hopper, 2 m for Walker2d);
* **SlopeEnv**: the floor tilted by 0.5 or 1.0 degree;
* the friction is identical to the flat floor.

The environments here subclass the Gymnasium v4 classes (:class:`~gymnasium.envs.mujoco.hopper_v4.HopperEnv`,
:class:`~gymnasium.envs.mujoco.walker2d_v4.Walker2dEnv`), so observation/action spaces, frame skip, reward, reset
distribution and termination logic are the base env's own code.  Only the MuJoCo model differs: the base XML is
edited by :mod:`sb3_rmbil.envs.layout` (the terrain's geometry and MJCF), written to a content-addressed cache file
and loaded through the base ``MujocoEnv._initialize_simulation``.

Health check: the base envs test the *absolute* torso height ``qpos[1]`` against ``healthy_z_range``.  On a 1 degree
slope the ground is 0.52 m higher after 30 m, so a fallen Hopper would still count as healthy, and an upright Walker2d
(range ``(0.8, 2.0)``) would be "unhealthy" after ~40 m uphill or ~25 m downhill.  By default
(``health_relative_to_ground=True``) the range is therefore shifted by the ground height under the torso
(:meth:`TerrainEnvMixin.ground_height`), which on flat ground is exactly the base check.  The observation is not
changed by default: ``obs[0]`` stays the absolute torso height, as in the base env (and the paper's envs). Uphill that
height carries an offset that grows with the distance walked (7-12 cm where Hopper policies fall, under one standard
deviation of the demonstrated height): on both Hopper slopes the expert and RMBIL fall after 8-12 m, and with
``height_obs_relative_to_ground=True`` (the torso height above the ground under it, like the health check) they walk
about 21 m, as on flat ground (``benchmarks/results/hopper_gac_x3/README.md``, "The slopes").
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco.hopper_v4 import HopperEnv
from gymnasium.envs.mujoco.walker2d_v4 import Walker2dEnv

from sb3_rmbil.envs.layout import (
    BOX_PREFIX,
    DEFAULT_HEIGHT_RANGE,
    DEFAULT_SLOPE_DEG,
    SLOPE_NAME,
    TERRAINS,
    TerrainLayout,
    build_terrain_xml,
    cache_xml,
)
from sb3_rmbil.registry import Registry

__all__ = [
    "BASE_ENVS",
    "TERRAINS",
    "HopperTerrainEnv",
    "IgnoreTermination",
    "TerrainEnvMixin",
    "TerrainLayout",
    "Walker2dTerrainEnv",
    "make_terrain_env",
]

_TERRAIN_STREAM = 0x7E22A1  # decorrelates the terrain generator from the env's own ``np_random`` for the same seed


class TerrainEnvMixin:
    """Adds a terrain to a Gymnasium v4 MuJoCo locomotion env; put it before the base class in the bases.

    The base env's ``__init__`` runs unchanged; the mixin only swaps the model file in ``_initialize_simulation``,
    draws box heights in :meth:`reset`, and shifts the health check by the local ground height.

    Seeding and redraw policy (``uneven``): the heights come from a terrain generator of their own, seeded from the
    ``seed`` of ``reset(seed=...)`` (so the base env's initial-state noise is unaffected: for a given seed the initial
    state equals the base env's). With ``redraw_terrain=True`` (default) every reset draws new heights from that
    generator, so ``reset(seed=s)`` followed by plain ``reset()`` calls gives the same sequence of terrains for the same
    ``s``; with ``redraw_terrain=False`` heights change only on a reset with an explicit seed. ``terrain_seed``
    fixes the terrain once at construction, regardless of any reset seed.

    Args:
        terrain: One of :data:`TERRAINS`.
        span: Box length along ``x`` in metres (``uneven`` only; default: the base env's paper value).
        height_range: ``(low, high)`` box heights in metres (``uneven`` only; default ``(0, 0.02)``).
        slope_deg: Incline angle in degrees, ``|slope_deg| < 45``, negative for downhill (``slope`` only; default 1).
        terrain_seed: Fixes the box heights for the env's lifetime (``uneven``; a slope has nothing random).
        terrain_length: Horizontal length of the terrain section in metres (default 50 m: ~30 m are needed for
            1000 steps of a 3-4 m/s expert).
        terrain_start: ``x`` in metres where the terrain begins; the robot starts at ``x = 0`` (default 1 m).
        redraw_terrain: Redraw the heights at every reset (see above).
        health_relative_to_ground: Measure ``healthy_z_range`` from the ground height under the torso rather than
            from ``z = 0`` (see the module docstring).
        height_obs_relative_to_ground: Observe the torso height above the ground under the torso instead of its
            absolute ``z`` (see the module docstring); False keeps the base env's observation.
        default_camera_config: Replaces the base env's free-camera settings (used with ``camera_id=-1``).
        **kwargs: Passed on to the base env (``terminate_when_unhealthy``, ``render_mode``, ``reset_noise_scale``, ...).
    """

    default_span: float = 1.0
    model: mujoco.MjModel
    data: mujoco.MjData
    fullpath: str
    _healthy_z_range: tuple[float, float]

    def __init__(
        self,
        terrain: str = "uneven",
        span: float | None = None,
        height_range: tuple[float, float] | None = None,
        slope_deg: float | None = None,
        terrain_seed: int | None = None,
        terrain_length: float = 50.0,
        terrain_start: float = 1.0,
        redraw_terrain: bool = True,
        health_relative_to_ground: bool = True,
        height_obs_relative_to_ground: bool = False,
        default_camera_config: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        TERRAINS.check(terrain)
        for name, value, owner in (
            ("span", span, "uneven"),
            ("height_range", height_range, "uneven"),
            ("slope_deg", slope_deg, "slope"),
        ):
            if value is not None and terrain != owner:
                raise ValueError(f"{name} only applies to terrain='{owner}', not terrain={terrain!r}")
        if height_range is not None and len(height_range) != 2:
            raise ValueError(f"height_range must be a (low, high) pair with 0 <= low <= high, got {height_range!r}")
        low, high = DEFAULT_HEIGHT_RANGE if height_range is None else height_range
        self.layout = TerrainLayout(
            terrain=terrain,
            span=float(self.default_span if span is None else span),
            height_range=(float(low), float(high)),
            slope_deg=float((DEFAULT_SLOPE_DEG if terrain == "slope" else 0.0) if slope_deg is None else slope_deg),
            terrain_start=float(terrain_start),
            terrain_length=float(terrain_length),
        )
        self._terrain_seed = terrain_seed
        self._redraw_terrain = redraw_terrain
        self._health_relative_to_ground = health_relative_to_ground
        self._height_obs_relative_to_ground = height_obs_relative_to_ground
        self._terrain_rng: np.random.Generator | None = None
        self._heights = np.zeros(self.layout.n_boxes)

        super().__init__(**kwargs)  # the base env: builds spaces, calls our _initialize_simulation

        self.box_geom_ids = np.array(
            [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"{BOX_PREFIX}{i}") for i in range(self.layout.n_boxes)],
            dtype=np.int64,
        )
        self.slope_geom_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, SLOPE_NAME)
        if terrain_seed is not None:
            self.set_terrain_heights(self._sample_heights(np.random.default_rng(terrain_seed)))
        if default_camera_config is not None:
            self.mujoco_renderer.default_cam_config = default_camera_config  # type: ignore[attr-defined]
        utils.EzPickle.__init__(
            self,
            terrain=terrain,
            span=span,
            height_range=height_range,
            slope_deg=slope_deg,
            terrain_seed=terrain_seed,
            terrain_length=terrain_length,
            terrain_start=terrain_start,
            redraw_terrain=redraw_terrain,
            health_relative_to_ground=health_relative_to_ground,
            height_obs_relative_to_ground=height_obs_relative_to_ground,
            default_camera_config=default_camera_config,
            **kwargs,
        )

    # --- model ---------------------------------------------------------------------------------------------------------
    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """Points ``fullpath`` at the terrain XML (built from the base XML), then loads it the base env's way."""
        self.base_xml_path = self.fullpath
        stem = f"{os.path.splitext(os.path.basename(self.fullpath))[0]}_{self.layout.terrain}"
        self.fullpath = cache_xml(build_terrain_xml(self.fullpath, self.layout), stem)
        return super()._initialize_simulation()  # type: ignore[misc]

    # --- terrain -------------------------------------------------------------------------------------------------------
    @property
    def terrain_heights(self) -> np.ndarray:
        """Current box heights in metres (``uneven``; empty otherwise)."""
        return self._heights.copy()

    def _sample_heights(self, rng: np.random.Generator) -> np.ndarray:
        low, high = self.layout.height_range
        return rng.uniform(low, high, size=self.layout.n_boxes)

    def set_terrain_heights(self, heights: Sequence[float] | np.ndarray) -> None:
        """Sets the box heights in place (one write to ``model.geom_pos``, no recompilation) and runs ``mj_forward``.

        Args:
            heights: One height per box, in metres.
        """
        heights = np.asarray(heights, dtype=np.float64)
        if heights.shape != (self.layout.n_boxes,):
            raise ValueError(f"expected {self.layout.n_boxes} heights, got shape {heights.shape}")
        if heights.size and (
            not np.all(np.isfinite(heights)) or heights.min() < 0 or heights.max() > self.layout.box_half_height
        ):
            raise ValueError(f"heights must lie in [0, {self.layout.box_half_height}] m")
        self._heights = heights.copy()
        if heights.size:
            self.model.geom_pos[self.box_geom_ids, 2] = heights - self.layout.box_half_height
        mujoco.mj_forward(self.model, self.data)

    def ground_height(self, x: float) -> float:
        """Height of the terrain's top surface at ``x`` (metres), as used by the health check."""
        lay = self.layout
        if lay.terrain == "uneven":
            i = math.floor((x - lay.terrain_start) / lay.span)
            return float(self._heights[i]) if 0 <= i < lay.n_boxes else 0.0
        if lay.terrain == "slope":
            if lay.terrain_start <= x <= lay.terrain_end:
                return (x - lay.terrain_start) * math.tan(lay.slope_rad)
            if lay.slope_deg < 0 and lay.patch_back <= x < lay.terrain_start:
                return 0.0
            return lay.floor_z
        return 0.0

    # --- gym API -------------------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Draws the terrain (see the class docstring for the policy), then runs the base env's reset."""
        if self.layout.n_boxes and self._terrain_seed is None:
            if seed is not None or self._terrain_rng is None:  # no seed on the first reset: fresh entropy, as gymnasium
                entropy = None if seed is None else np.random.SeedSequence([seed, _TERRAIN_STREAM])
                self._terrain_rng = np.random.default_rng(entropy)
                draw = True
            else:
                draw = self._redraw_terrain
            if draw:
                self.set_terrain_heights(self._sample_heights(self._terrain_rng))
        return super().reset(seed=seed, options=options)  # type: ignore[misc]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """The base env's step; ``info`` also gets ``ground_height`` (under the torso) and ``is_healthy``."""
        obs, reward, terminated, truncated, info = super().step(action)  # type: ignore[misc]
        info["ground_height"] = self.ground_height(float(self.data.qpos[0]))
        info["is_healthy"] = bool(self.is_healthy)
        return obs, reward, terminated, truncated, info

    def _get_obs(self) -> np.ndarray:
        """The base env's observation; with ``height_obs_relative_to_ground`` the torso height is taken from the
        ground under the torso."""
        obs = super()._get_obs()  # type: ignore[misc]
        if self._height_obs_relative_to_ground:
            z = 0 if self._exclude_current_positions_from_observation else 1  # type: ignore[attr-defined]
            obs[z] -= self.ground_height(float(self.data.qpos[0]))
        return obs

    @property
    def is_healthy(self) -> bool:
        """The base env's health check, with ``healthy_z_range`` measured from the ground under the torso."""
        if not self._health_relative_to_ground:
            return bool(super().is_healthy)  # type: ignore[misc]
        base_range = self._healthy_z_range
        ground = self.ground_height(float(self.data.qpos[0]))
        self._healthy_z_range = (base_range[0] + ground, base_range[1] + ground)
        try:
            return bool(super().is_healthy)  # type: ignore[misc]
        finally:
            self._healthy_z_range = base_range


class HopperTerrainEnv(TerrainEnvMixin, HopperEnv):
    """Hopper-v4 on a terrain (see :class:`TerrainEnvMixin`); the paper's box span is 1 m."""

    default_span = 1.0


class Walker2dTerrainEnv(TerrainEnvMixin, Walker2dEnv):
    """Walker2d-v4 on a terrain (see :class:`TerrainEnvMixin`); the paper's box span is 2 m."""

    default_span = 2.0


BASE_ENVS: Registry[type[TerrainEnvMixin]] = Registry("base env", {"Hopper": HopperTerrainEnv, "Walker2d": Walker2dTerrainEnv})
"""Base envs (Gymnasium v4) that accept a terrain, by name."""


def make_terrain_env(base_env: str = "Hopper", terrain: str = "uneven", **kwargs: Any) -> gym.Env:
    """Builds a terrain env (the entry point of the ``sb3_rmbil/*`` IDs).

    Args:
        base_env: One of :data:`BASE_ENVS` (``"Hopper"``, ``"Walker2d"``).
        terrain: One of :data:`TERRAINS`.
        **kwargs: See :class:`TerrainEnvMixin` and the base env.

    Returns:
        The (unwrapped) env.

    Raises:
        ValueError: For an unknown base env or terrain, or a geometry argument out of range.
    """
    return BASE_ENVS.get(base_env)(terrain=terrain, **kwargs)  # type: ignore[return-value]


class IgnoreTermination(gym.Wrapper):
    """Never reports ``terminated=True``, so an episode runs until the time limit (1000 steps) even after a fall.

    The reward is untouched. Note the difference from the base env's ``terminate_when_unhealthy=False``: with that
    kwarg the healthy bonus becomes 0 while unhealthy, whereas this wrapper over a default env keeps the bonus
    (the base env pays it whenever ``terminate_when_unhealthy=True``). ``info["termination_ignored"]`` is set on
    steps whose termination was suppressed.
    """

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Steps the env and drops the termination signal."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated:
            info = {**info, "termination_ignored": True}
        return obs, reward, False, truncated, info
