"""The terrain's geometry and its MJCF (``sb3_rmbil.envs.layout``), without building an env."""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET

import gymnasium.envs.mujoco
import mujoco
import pytest

from sb3_rmbil.envs.layout import BOX_PREFIX, PATCH_NAME, SLOPE_NAME, TerrainLayout, build_terrain_xml, cache_xml

ASSETS = os.path.join(os.path.dirname(gymnasium.envs.mujoco.__file__), "assets")
HOPPER_XML = os.path.join(ASSETS, "hopper.xml")


def _geoms(xml: str) -> dict[str, ET.Element]:
    return {g.get("name", ""): g for g in ET.fromstring(xml).find("worldbody").findall("geom")}


def test_uneven_layout_counts_contiguous_boxes() -> None:
    layout = TerrainLayout("uneven", span=2.0, terrain_start=1.0, terrain_length=9.0)
    assert layout.n_boxes == 5  # ceil(9 / 2)
    assert layout.terrain_end == pytest.approx(11.0)
    assert layout.box_half_height >= layout.height_range[1]
    assert TerrainLayout("slope", slope_deg=1.0).n_boxes == 0


def test_uneven_xml_has_one_floor_copy_per_box() -> None:
    layout = TerrainLayout("uneven", span=1.0, terrain_start=1.0, terrain_length=4.0)
    xml = build_terrain_xml(HOPPER_XML, layout)
    geoms = _geoms(xml)
    boxes = [geoms[f"{BOX_PREFIX}{i}"] for i in range(layout.n_boxes)]
    floor = geoms["floor"]
    for i, box in enumerate(boxes):
        x, _, z = (float(v) for v in box.get("pos").split())
        assert x == pytest.approx(1.5 + i)
        assert z == pytest.approx(-layout.box_half_height)  # top at z = 0 until the heights are set
        for attr in ("friction", "condim", "solref", "solimp", "margin"):
            assert box.get(attr) == floor.get(attr)
    assert f"{BOX_PREFIX}{layout.n_boxes}" not in geoms
    mujoco.MjModel.from_xml_path(cache_xml(xml, "test_layout_uneven"))  # the edited model compiles


@pytest.mark.parametrize("slope_deg", [1.0, -1.0])
def test_slope_xml_tilts_the_incline_and_patches_a_downhill_start(slope_deg: float) -> None:
    layout = TerrainLayout("slope", slope_deg=slope_deg, terrain_length=10.0)
    geoms = _geoms(build_terrain_xml(HOPPER_XML, layout))
    w, _, y, _ = (float(v) for v in geoms[SLOPE_NAME].get("quat").split())
    assert 2 * math.atan2(-y, w) == pytest.approx(math.radians(slope_deg))
    assert (PATCH_NAME in geoms) == (slope_deg < 0)
    floor_z = float(geoms["floor"].get("pos", "0 0 0").split()[2])
    assert floor_z == pytest.approx(layout.floor_z)
    if slope_deg < 0:  # the floor plane lies below the descent's end, so it cannot cut the incline off
        assert floor_z < 10.0 * math.tan(math.radians(slope_deg))
    else:
        assert floor_z == 0.0


def test_flat_xml_is_the_base_model() -> None:
    xml = build_terrain_xml(HOPPER_XML, TerrainLayout("flat"))
    with open(HOPPER_XML) as fh:
        assert set(_geoms(xml)) == set(_geoms(fh.read()))


def test_a_model_without_a_floor_is_refused(tmp_path) -> None:
    path = tmp_path / "no_floor.xml"
    path.write_text("<mujoco><worldbody><geom name='ground' type='plane' size='1 1 1'/></worldbody></mujoco>")
    with pytest.raises(ValueError, match="no <worldbody><geom name='floor'>"):
        build_terrain_xml(str(path), TerrainLayout("uneven"))


def test_cache_is_content_addressed() -> None:
    first = cache_xml("<mujoco/>", "test_layout_cache")
    assert cache_xml("<mujoco/>", "test_layout_cache") == first
    other = cache_xml("<mujoco><worldbody/></mujoco>", "test_layout_cache")
    assert other != first
    with open(first) as fh:
        assert fh.read() == "<mujoco/>"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"terrain": "hills"}, "terrain"),
        ({"terrain": "uneven", "span": 0.0}, "span"),
        ({"terrain": "uneven", "height_range": (0.02, 0.01)}, "height_range"),
        ({"terrain": "slope", "slope_deg": 45.0}, "slope_deg"),
        ({"terrain": "slope", "terrain_length": math.inf}, "terrain_length"),
        ({"terrain": "uneven", "terrain_start": -1.0}, "terrain_start"),
    ],
)
def test_bad_geometry_names_the_argument(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TerrainLayout(**kwargs)
