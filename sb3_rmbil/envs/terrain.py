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
edited (terrain geoms are deep copies of the ``floor`` geom, so they share its friction, ``condim``, ``solref``,
``solimp`` and ``margin``), written to a content-addressed cache file and loaded through the base
``MujocoEnv._initialize_simulation``.

Layout (``x`` is the direction of travel, the robot starts at ``x = 0`` on the base env's flat floor):

* ``uneven``: ``ceil(terrain_length / span)`` boxes, contiguous, starting at ``x = terrain_start``.  Each box's top
  is at its height ``h_i``; its bottom is below the floor plane, so a height change is one in-place write of
  ``model.geom_pos`` (no recompilation).
* ``slope``: flat floor for ``x < terrain_start``, then a rigid incline of horizontal length ``terrain_length``
  rising at ``slope_deg`` (uphill in ``+x``; a negative angle goes downhill).  Uphill keeps the base floor plane under
  the start; downhill replaces the start area by a flat box (top at ``z = 0``, same contact parameters) and lowers
  the floor plane below the end of the incline, since an infinite plane at ``z = 0`` would cut the descent off.
* ``flat``: the unmodified base model (a control for tests and comparisons).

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

import hashlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco.hopper_v4 import HopperEnv
from gymnasium.envs.mujoco.walker2d_v4 import Walker2dEnv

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

TERRAINS: Registry[str] = Registry(
    "terrain",
    {
        "flat": "the unmodified base floor (control)",
        "uneven": "contiguous boxes of fixed span along x with random heights (paper's UnevenEnv)",
        "slope": "flat patch, then a floor tilted by slope_deg degrees, uphill in +x (paper's SlopeEnv)",
    },
)
"""Terrain kinds accepted by the ``terrain`` argument."""

DEFAULT_HEIGHT_RANGE: tuple[float, float] = (0.0, 0.02)
DEFAULT_SLOPE_DEG = 1.0
MAX_ABS_SLOPE_DEG = 45.0
BOX_PREFIX = "terrain_box_"
SLOPE_NAME = "terrain_slope"
PATCH_NAME = "terrain_start_patch"
TERRAIN_MATERIAL = "sb3_rmbil_terrain"
_TERRAIN_STREAM = 0x7E22A1  # decorrelates the terrain generator from the env's own ``np_random`` for the same seed
_FLOOR = "floor"


def _fmt(*values: float) -> str:
    """Formats floats for MuJoCo XML without losing precision."""
    return " ".join(repr(float(v)) for v in values)


@dataclass(frozen=True)
class TerrainLayout:
    """Validated geometry of one terrain (all lengths in metres, angle in degrees).

    Args:
        terrain: One of :data:`TERRAINS`.
        span: Box length along ``x`` (``uneven``).
        height_range: ``(low, high)`` of the box heights (``uneven``).
        slope_deg: Incline angle (``slope``); positive goes uphill in ``+x``.
        terrain_start: ``x`` where the terrain begins.
        terrain_length: Horizontal length of the terrain section.
        half_width: Half extent of the terrain geoms along ``y`` (visual only: the robots are planar).
    """

    terrain: str
    span: float = 1.0
    height_range: tuple[float, float] = DEFAULT_HEIGHT_RANGE
    slope_deg: float = 0.0
    terrain_start: float = 1.0
    terrain_length: float = 50.0
    half_width: float = 1.0

    def __post_init__(self) -> None:
        TERRAINS.check(self.terrain)
        if not (math.isfinite(self.span) and self.span > 0):
            raise ValueError(f"span must be a finite length > 0 m, got {self.span!r}")
        low, high = self.height_range
        if not (math.isfinite(low) and math.isfinite(high) and 0.0 <= low <= high):
            raise ValueError(f"height_range must satisfy 0 <= low <= high (finite, metres), got {self.height_range!r}")
        if not (math.isfinite(self.slope_deg) and abs(self.slope_deg) < MAX_ABS_SLOPE_DEG):
            raise ValueError(
                f"slope_deg must be in the open range (-{MAX_ABS_SLOPE_DEG:g}, {MAX_ABS_SLOPE_DEG:g}) degrees, "
                f"got {self.slope_deg!r}"
            )
        if not (math.isfinite(self.terrain_start) and self.terrain_start >= 0):
            raise ValueError(f"terrain_start must be a finite x >= 0 m, got {self.terrain_start!r}")
        if not (math.isfinite(self.terrain_length) and self.terrain_length > 0):
            raise ValueError(f"terrain_length must be a finite length > 0 m, got {self.terrain_length!r}")

    @property
    def n_boxes(self) -> int:
        """Number of boxes of the ``uneven`` terrain (0 otherwise)."""
        if self.terrain != "uneven":
            return 0
        return max(1, math.ceil(self.terrain_length / self.span - 1e-9))

    @property
    def box_half_height(self) -> float:
        """Fixed half height of the boxes: deep enough that every box reaches below the floor plane."""
        return max(0.05, self.height_range[1])

    @property
    def slope_rad(self) -> float:
        """Incline angle in radians."""
        return math.radians(self.slope_deg)

    @property
    def terrain_end(self) -> float:
        """``x`` where the terrain section ends."""
        if self.terrain == "uneven":
            return self.terrain_start + self.n_boxes * self.span
        return self.terrain_start + self.terrain_length

    @property
    def slope_half_thickness(self) -> float:
        """Half thickness of the incline and start-patch slabs."""
        return 0.25

    @property
    def floor_z(self) -> float:
        """Height of the base floor plane (lowered below the incline's end for a downhill slope)."""
        if self.terrain == "slope" and self.slope_deg < 0:
            return self.terrain_length * math.tan(self.slope_rad) - 0.5
        return 0.0

    @property
    def patch_back(self) -> float:
        """``x`` where the downhill start patch begins (behind the robot)."""
        return -20.0


def build_terrain_xml(base_xml_path: str, layout: TerrainLayout) -> str:
    """Returns the base model's XML with the terrain geoms added (box heights all 0: they are set in place later).

    Args:
        base_xml_path: The base env's model file (``hopper.xml`` / ``walker2d.xml`` of Gymnasium's assets).
        layout: The terrain geometry.

    Returns:
        The edited MJCF document.
    """
    root = ET.parse(base_xml_path).getroot()
    worldbody = root.find("worldbody")
    floor = worldbody.find(f"geom[@name='{_FLOOR}']") if worldbody is not None else None
    if worldbody is None or floor is None:
        raise ValueError(f"{base_xml_path} has no <worldbody><geom name='{_FLOOR}'>; cannot add a terrain to it")
    if layout.terrain == "flat":
        return ET.tostring(root, encoding="unicode")

    # Stretch the floor's rendered rectangle (collision with a plane is infinite anyway) over the whole terrain,
    # keeping the checker squares the same size.
    size = [float(s) for s in floor.get("size", "20 20 0.125").split()]
    needed = layout.terrain_end + 10.0
    if size[0] < needed:
        material_name = floor.get("material")
        material = root.find(f"asset/material[@name='{material_name}']") if material_name else None
        if material is not None and material.get("texrepeat"):
            rep = [float(r) for r in material.get("texrepeat", "1 1").split()]
            material.set("texrepeat", _fmt(rep[0] * needed / size[0], rep[1]))
        size[0] = needed
        floor.set("size", _fmt(*size))

    index = list(worldbody).index(floor)
    asset = root.find("asset")
    if asset is None:
        asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "material", name=TERRAIN_MATERIAL, specular="0.3", shininess="0.3")  # untextured: shows geom rgba

    def copy_floor(name: str, pos: Sequence[float], half_size: Sequence[float], rgba: str, keep_material: bool) -> ET.Element:
        geom = ET.fromstring(ET.tostring(floor))  # deep copy: same friction/condim/solref/solimp/margin as the floor
        geom.set("name", name)
        geom.set("type", "box")
        geom.set("pos", _fmt(*pos))
        geom.set("size", _fmt(*half_size))
        geom.set("rgba", rgba)
        if not keep_material:
            geom.set("material", TERRAIN_MATERIAL)  # visual only; overrides a default-class material such as Hopper's
        return geom

    new: list[ET.Element] = []
    if layout.terrain == "uneven":
        hz = layout.box_half_height
        for i in range(layout.n_boxes):
            x = layout.terrain_start + (i + 0.5) * layout.span
            rgba = "0.62 0.5 0.38 1" if i % 2 == 0 else "0.45 0.36 0.27 1"
            new.append(copy_floor(f"{BOX_PREFIX}{i}", (x, 0.0, -hz), (layout.span / 2, layout.half_width, hz), rgba, False))
    else:  # slope
        theta, half_t = layout.slope_rad, layout.slope_half_thickness
        half_len = layout.terrain_length / math.cos(theta) / 2
        u = np.array([math.cos(theta), 0.0, math.sin(theta)])  # along the incline
        n = np.array([-math.sin(theta), 0.0, math.cos(theta)])  # incline normal
        centre = np.array([layout.terrain_start, 0.0, 0.0]) + half_len * u - half_t * n
        slope = copy_floor(SLOPE_NAME, centre, (half_len, layout.half_width, half_t), "0.55 0.68 0.85 1", False)
        # rotation about +y by -theta maps local +x onto u and local +z onto n
        slope.set("quat", _fmt(math.cos(theta / 2), 0.0, -math.sin(theta / 2), 0.0))
        new.append(slope)
        if layout.slope_deg < 0:
            floor.set("pos", _fmt(0.0, 0.0, layout.floor_z))
            half_patch = (layout.terrain_start - layout.patch_back) / 2
            new.append(
                copy_floor(
                    PATCH_NAME,
                    (layout.patch_back + half_patch, 0.0, -half_t),
                    (half_patch, max(layout.half_width, size[1]), half_t),
                    floor.get("rgba", "0.8 0.9 0.8 1"),
                    True,
                )
            )
    for offset, geom in enumerate(new, start=1):
        worldbody.insert(index + offset, geom)
    return ET.tostring(root, encoding="unicode")


def _cache_xml(text: str, stem: str) -> str:
    """Writes ``text`` atomically to a content-addressed file in the temp dir and returns its path."""
    cache_dir = os.path.join(tempfile.gettempdir(), "sb3_rmbil_terrains")
    os.makedirs(cache_dir, exist_ok=True)
    digest = hashlib.sha1(text.encode()).hexdigest()[:16]
    path = os.path.join(cache_dir, f"{stem}_{digest}.xml")
    if not os.path.exists(path):
        fd, tmp = tempfile.mkstemp(dir=cache_dir, suffix=".xml.tmp")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)  # atomic: parallel workers never read a half-written file
    return path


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
        self.fullpath = _cache_xml(build_terrain_xml(self.fullpath, self.layout), stem)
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
