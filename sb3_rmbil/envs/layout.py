"""The geometry of a disturbance terrain, and the base MJCF edited to carry it (:mod:`sb3_rmbil.envs.terrain`'s model).

Terrain geoms are deep copies of the base model's ``floor`` geom, so they share its friction, ``condim``, ``solref``,
``solimp`` and ``margin``: only the ground's shape changes.

Layout (``x`` is the direction of travel, the robot starts at ``x = 0`` on the base env's flat floor):

* ``uneven``: ``ceil(terrain_length / span)`` boxes, contiguous, starting at ``x = terrain_start``.  Each box's top
  is at its height ``h_i``; its bottom is below the floor plane, so a height change is one in-place write of
  ``model.geom_pos`` (no recompilation).
* ``slope``: flat floor for ``x < terrain_start``, then a rigid incline of horizontal length ``terrain_length``
  rising at ``slope_deg`` (uphill in ``+x``; a negative angle goes downhill).  Uphill keeps the base floor plane under
  the start; downhill replaces the start area by a flat box (top at ``z = 0``, same contact parameters) and lowers
  the floor plane below the end of the incline, since an infinite plane at ``z = 0`` would cut the descent off.
* ``flat``: the unmodified base model (a control for tests and comparisons).
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sb3_rmbil.registry import Registry

__all__ = [
    "BOX_PREFIX",
    "DEFAULT_HEIGHT_RANGE",
    "DEFAULT_SLOPE_DEG",
    "PATCH_NAME",
    "SLOPE_NAME",
    "TERRAINS",
    "TerrainLayout",
    "build_terrain_xml",
    "cache_xml",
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


def cache_xml(text: str, stem: str) -> str:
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
