"""Tests of the ``sb3_rmbil/*`` disturbance terrains (paper Table "Robustness Environments Setting", appendix C.3)."""

from __future__ import annotations

import json
import math
import os
import pickle
import subprocess
import sys
import time
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from sb3_rmbil.envs import TERRAIN_ENV_IDS, register_envs
from sb3_rmbil.envs.terrain import BOX_PREFIX, SLOPE_NAME, IgnoreTermination, make_terrain_env

IDS = list(TERRAIN_ENV_IDS)
UNEVEN = {"sb3_rmbil/HopperUneven-v0": 1.0, "sb3_rmbil/Walker2dUneven-v0": 2.0}
SLOPES = {
    "sb3_rmbil/HopperSlope05-v0": 0.5,
    "sb3_rmbil/HopperSlope10-v0": 1.0,
    "sb3_rmbil/Walker2dSlope05-v0": 0.5,
    "sb3_rmbil/Walker2dSlope10-v0": 1.0,
}
BASE = {env_id: f"{kw['base_env']}-v4" for env_id, kw in TERRAIN_ENV_IDS.items()}

# --- fresh interpreters (run in parallel, once per session) ------------------------------------------------------------
_MAKE_ALL = f"""
import json, sys
import gymnasium as gym
import numpy as np
out = {{}}
for env_id in {IDS!r}:
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    env.step(env.action_space.sample())
    out[env_id] = [list(env.observation_space.shape), list(env.action_space.shape), type(env.unwrapped).__name__]
    env.close()
print("RESULT" + json.dumps(out))
if "--render" in sys.argv:  # headless rgb_array (MUJOCO_GL=egl); an error is reported, not raised
    try:
        env = gym.make("sb3_rmbil/HopperUneven-v0", render_mode="rgb_array", width=96, height=64)
        env.reset(seed=0)
        img = np.asarray(env.render())
        env.close()
        print("RENDER" + json.dumps([list(img.shape), str(img.dtype), float(img.std())]))
    except Exception as exc:
        print("RENDER" + json.dumps(repr(exc)))
"""
_SCRIPTS = {
    # the user imports only gymnasium: the IDs come from the ``gymnasium.envs`` entry point (and it renders headless)
    "gym_only": [_MAKE_ALL, "--render"],
    # ``import sb3_rmbil`` first: it imports gymnasium, whose plugin loader re-enters sb3_rmbil.envs mid-import
    "ours_first": ["import sb3_rmbil\n" + _MAKE_ALL],
}


@pytest.fixture(scope="module")
def fresh_runs() -> dict[str, subprocess.CompletedProcess]:
    """Runs each script of ``_SCRIPTS`` in its own fresh interpreter (all at once) and returns the results."""
    env = {**os.environ, "MUJOCO_GL": "egl"}
    procs = {
        name: subprocess.Popen(
            [sys.executable, "-c", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        for name, args in _SCRIPTS.items()
    }
    results = {}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=120)
        results[name] = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    return results


def _result(run: subprocess.CompletedProcess, tag: str = "RESULT") -> object:
    assert run.returncode == 0, run.stderr[-3000:]
    line = next(line for line in run.stdout.splitlines() if line.startswith(tag))
    return json.loads(line[len(tag) :])


@pytest.mark.parametrize("script", ["gym_only", "ours_first"])
def test_ids_make_in_fresh_interpreter(fresh_runs: dict, script: str) -> None:
    made = _result(fresh_runs[script])
    assert sorted(made) == sorted(IDS)
    for env_id, (obs_shape, act_shape, cls) in made.items():
        assert obs_shape == ([11] if "Hopper" in env_id else [17])
        assert act_shape == ([3] if "Hopper" in env_id else [6])
        assert cls == ("HopperTerrainEnv" if "Hopper" in env_id else "Walker2dTerrainEnv")


def test_rgb_array_renders_headless(fresh_runs: dict) -> None:
    result = _result(fresh_runs["gym_only"], "RENDER")
    if isinstance(result, str) and ("EGL" in result or "OpenGL" in result or "MUJOCO_GL" in result):
        pytest.skip(f"no EGL on this machine: {result}")
    shape, dtype, std = result
    assert shape == [64, 96, 3] and dtype == "uint8" and std > 1.0


def test_register_envs_is_idempotent() -> None:
    specs = {env_id: gym.spec(env_id) for env_id in IDS}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an ID is overridden
        register_envs()
        register_envs()
    assert all(gym.spec(env_id) is spec for env_id, spec in specs.items())
    assert all(gym.spec(env_id).max_episode_steps == 1000 for env_id in IDS)


# --- geometry ----------------------------------------------------------------------------------------------------------
def _ray_height(env: gym.Env, x: float) -> tuple[float, str]:
    """Height of the first static surface below (x, y=0.5) (off the robot's plane), measured by ``mj_ray``."""
    model, data = env.unwrapped.model, env.unwrapped.data
    geom = np.array([-1], dtype=np.int32)
    dist = mujoco.mj_ray(model, data, np.array([x, 0.5, 10.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geom)
    return 10.0 - dist, model.geom(int(geom[0])).name


def _terrain_geoms(model: mujoco.MjModel) -> list[int]:
    return [g for g in range(model.ngeom) if model.geom(g).name.startswith("terrain_")]


@pytest.mark.parametrize("env_id", list(UNEVEN))
def test_uneven_geometry(env_id: str) -> None:
    span = UNEVEN[env_id]
    env = gym.make(env_id)
    env.reset(seed=1)
    u = env.unwrapped
    model = u.model
    boxes = [g for g in range(model.ngeom) if model.geom(g).name.startswith(BOX_PREFIX)]
    assert len(boxes) == math.ceil(50.0 / span)  # default terrain_length 50 m
    assert all(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX for g in boxes)
    np.testing.assert_allclose(2 * model.geom_size[boxes, 0], span)
    lefts = model.geom_pos[boxes, 0] - model.geom_size[boxes, 0]
    np.testing.assert_allclose(lefts, 1.0 + span * np.arange(len(boxes)), atol=1e-12)  # contiguous, from x = 1 m
    tops = u.data.geom_xpos[boxes, 2] + model.geom_size[boxes, 2]
    assert tops.min() >= 0.0 and tops.max() <= 0.02 and np.ptp(tops) > 0.01
    bottoms = u.data.geom_xpos[boxes, 2] - model.geom_size[boxes, 2]
    assert bottoms.max() < 0.0  # every box reaches below the floor: no gaps
    np.testing.assert_allclose(tops, u.terrain_heights, atol=1e-12)
    # the surface a foot meets, probed by rays at box centres and near box edges, and on the start patch
    for i in (0, 1, len(boxes) // 2, len(boxes) - 1):
        for frac in (0.05, 0.5, 0.95):
            z, name = _ray_height(env, 1.0 + (i + frac) * span)
            assert name == f"{BOX_PREFIX}{i}" and z == pytest.approx(tops[i], abs=1e-9)
    assert _ray_height(env, 0.5) == (pytest.approx(0.0, abs=1e-12), "floor")


@pytest.mark.parametrize("env_id", list(SLOPES))
def test_slope_geometry(env_id: str) -> None:
    angle = math.radians(SLOPES[env_id])
    env = gym.make(env_id)
    env.reset(seed=0)
    u = env.unwrapped
    gid = mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_GEOM, SLOPE_NAME)
    assert gid >= 0
    normal = u.data.geom_xmat[gid].reshape(3, 3)[:, 2]  # the slab's local +z (its top face) in world coordinates
    measured = math.atan2(-normal[0], normal[2])  # > 0: rises towards +x
    assert abs(measured - angle) < 1e-6
    assert abs(normal[1]) < 1e-12
    assert _ray_height(env, 0.5) == (pytest.approx(0.0, abs=1e-12), "floor")  # flat start patch
    for x in (1.5, 10.0, 30.0, 50.5):
        z, name = _ray_height(env, x)
        assert name == SLOPE_NAME and z == pytest.approx((x - 1.0) * math.tan(angle), abs=1e-9)
        assert u.ground_height(x) == pytest.approx(z, abs=1e-9)


def test_downhill_slope_geometry() -> None:
    env = make_terrain_env("Walker2d", "slope", slope_deg=-1.0)
    env.reset(seed=0)
    assert _ray_height(env, 0.2)[0] == pytest.approx(0.0, abs=1e-12)
    for x in (2.0, 25.0, 50.0):
        z, name = _ray_height(env, x)
        assert name == SLOPE_NAME and z == pytest.approx(-(x - 1.0) * math.tan(math.radians(1.0)), abs=1e-9)


@pytest.mark.parametrize("env_id", ["sb3_rmbil/HopperUneven-v0", "sb3_rmbil/Walker2dSlope10-v0"])
def test_terrain_contact_parameters_match_the_floor(env_id: str) -> None:
    model = gym.make(env_id).unwrapped.model
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    geoms = _terrain_geoms(model)
    assert geoms
    for field in ("geom_friction", "geom_condim", "geom_contype", "geom_conaffinity", "geom_solref", "geom_solimp"):
        values = getattr(model, field)
        np.testing.assert_array_equal(values[geoms], np.broadcast_to(values[floor], values[geoms].shape), err_msg=field)
    for field in ("geom_margin", "geom_gap", "geom_solmix", "geom_priority"):
        np.testing.assert_array_equal(getattr(model, field)[geoms], getattr(model, field)[floor], err_msg=field)


def test_box_heights_change_in_place_without_recompiling() -> None:
    env = gym.make("sb3_rmbil/HopperUneven-v0")
    env.reset(seed=0)
    model_before = env.unwrapped.model
    first = env.unwrapped.terrain_heights
    env.reset(seed=1)
    assert env.unwrapped.model is model_before
    assert not np.allclose(first, env.unwrapped.terrain_heights)
    z, _ = _ray_height(env, 1.5)
    assert z == pytest.approx(env.unwrapped.terrain_heights[0], abs=1e-9)


# --- seeding -----------------------------------------------------------------------------------------------------------
def _heights(env_id: str, seed: int | None, **kwargs: object) -> np.ndarray:
    env = gym.make(env_id, **kwargs)
    env.reset(seed=seed)
    return env.unwrapped.terrain_heights


@pytest.mark.parametrize("env_id", list(UNEVEN))
def test_seeding_is_deterministic(env_id: str) -> None:
    np.testing.assert_array_equal(_heights(env_id, 7), _heights(env_id, 7))
    assert not np.allclose(_heights(env_id, 7), _heights(env_id, 8))


def test_terrain_seed_fixes_the_terrain() -> None:
    env_id = "sb3_rmbil/HopperUneven-v0"
    fixed = _heights(env_id, 1, terrain_seed=3)
    np.testing.assert_array_equal(fixed, _heights(env_id, 2, terrain_seed=3))
    assert not np.allclose(fixed, _heights(env_id, 1, terrain_seed=4))
    env = gym.make(env_id, terrain_seed=3)
    for seed in (None, 5, None):
        env.reset(seed=seed)
        np.testing.assert_array_equal(env.unwrapped.terrain_heights, fixed)


def test_redraw_policy() -> None:
    def sequence(**kwargs: object) -> list[np.ndarray]:
        env = gym.make("sb3_rmbil/HopperUneven-v0", **kwargs)
        env.reset(seed=11)
        out = [env.unwrapped.terrain_heights]
        for _ in range(2):
            env.reset()
            out.append(env.unwrapped.terrain_heights)
        env.reset(seed=11)
        out.append(env.unwrapped.terrain_heights)
        return out

    a, b = sequence(), sequence()
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)  # same seed, same sequence of terrains
    assert not np.allclose(a[0], a[1]) and not np.allclose(a[1], a[2])  # redrawn every reset
    np.testing.assert_array_equal(a[0], a[3])
    kept = sequence(redraw_terrain=False)
    for x in kept:
        np.testing.assert_array_equal(x, kept[0])  # only an explicit seed redraws


# --- behaviour shared with the base env --------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_spaces_and_timing_equal_the_base_env(env_id: str) -> None:
    env, base = gym.make(env_id), gym.make(BASE[env_id])
    assert env.observation_space == base.observation_space
    assert env.action_space == base.action_space
    assert env.unwrapped.frame_skip == base.unwrapped.frame_skip and env.unwrapped.dt == base.unwrapped.dt
    assert env.spec.max_episode_steps == base.spec.max_episode_steps == 1000


@pytest.mark.parametrize("env_id", IDS)
def test_start_is_the_base_env_until_the_terrain(env_id: str) -> None:
    """Same initial state and, before the robot reaches x = 1 m, bit-identical observations and rewards."""
    env, base = gym.make(env_id, terminate_when_unhealthy=False), gym.make(BASE[env_id], terminate_when_unhealthy=False)
    obs, _ = env.reset(seed=3)
    obs_base, _ = base.reset(seed=3)
    np.testing.assert_array_equal(obs, obs_base)
    rng = np.random.default_rng(0)
    for _ in range(100):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        step, step_base = env.step(action), base.step(action)
        np.testing.assert_array_equal(step[0], step_base[0])
        assert step[1:4] == step_base[1:4]
    assert env.unwrapped.data.qpos[0] < 1.0


@pytest.mark.parametrize("base_env", ["Hopper", "Walker2d"])
def test_flat_terrain_is_the_base_env(base_env: str) -> None:
    """The mixin alone (no terrain geoms) changes nothing: 300 steps bit-identical to the v4 env, falls included."""
    env = gym.wrappers.TimeLimit(make_terrain_env(base_env, "flat", terminate_when_unhealthy=False), 1000)
    base = gym.make(f"{base_env}-v4", terminate_when_unhealthy=False)
    assert env.unwrapped.model.ngeom == base.unwrapped.model.ngeom
    np.testing.assert_array_equal(env.reset(seed=4)[0], base.reset(seed=4)[0])
    rng = np.random.default_rng(1)
    for _ in range(300):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        step, step_base = env.step(action), base.step(action)
        np.testing.assert_array_equal(step[0], step_base[0])
        assert step[1:4] == step_base[1:4]


@pytest.mark.parametrize(
    "env_id, ignore",
    [("sb3_rmbil/HopperUneven-v0", "kwarg"), ("sb3_rmbil/Walker2dSlope10-v0", "wrapper")],
)
def test_1000_random_steps_with_termination_ignored(env_id: str, ignore: str) -> None:
    env = gym.make(env_id, terminate_when_unhealthy=False) if ignore == "kwarg" else IgnoreTermination(gym.make(env_id))
    env.reset(seed=0)
    env.action_space.seed(0)
    start, unhealthy, steps = time.perf_counter(), 0, 0
    truncated = False
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        assert not terminated and np.all(np.isfinite(obs)) and math.isfinite(reward)
        unhealthy += not info["is_healthy"]
    assert steps == 1000
    assert unhealthy > 0  # random actions fall: the termination really was ignored
    assert time.perf_counter() - start < 10.0


def test_ignore_termination_wrapper_keeps_the_reward() -> None:
    plain, wrapped = gym.make("sb3_rmbil/HopperSlope05-v0"), IgnoreTermination(gym.make("sb3_rmbil/HopperSlope05-v0"))
    plain.reset(seed=2)
    wrapped.reset(seed=2)
    action = np.array([1.0, -1.0, 1.0], dtype=np.float32)
    for _ in range(300):
        p, w = plain.step(action), wrapped.step(action)
        assert p[1] == w[1] and not w[2]
        if p[2]:
            assert w[4]["termination_ignored"]
            return
    pytest.fail("the hopper never fell, so the wrapper was not exercised")


def _set_upright(env: gym.Env, x: float, z: float) -> None:
    u = env.unwrapped
    qpos = u.init_qpos.copy()
    qpos[0], qpos[1] = x, z
    u.set_state(qpos, u.init_qvel.copy())


def test_health_check_is_relative_to_the_ground_on_slopes() -> None:
    rel, absolute = (
        gym.make("sb3_rmbil/HopperSlope10-v0"),
        gym.make("sb3_rmbil/HopperSlope10-v0", health_relative_to_ground=False),
    )
    for env in (rel, absolute):
        env.reset(seed=0)
    x = 41.0
    ground = rel.unwrapped.ground_height(x)
    assert ground == pytest.approx(40.0 * math.tan(math.radians(1.0)))
    _set_upright(rel, x, ground + 1.25)
    assert rel.unwrapped.is_healthy
    for env in (rel, absolute):  # torso 0.3 m above the incline: fallen
        _set_upright(env, x, ground + 0.3)
    assert not rel.unwrapped.is_healthy
    assert absolute.unwrapped.is_healthy  # the base env's absolute check misses the fall
    walker = gym.make("sb3_rmbil/Walker2dSlope10-v0")
    walker.reset(seed=0)
    _set_upright(walker, 51.0, walker.unwrapped.ground_height(51.0) + 1.25)  # absolute z 2.12 > 2.0
    assert walker.unwrapped.is_healthy


@pytest.mark.parametrize("base", ["Hopper", "Walker2d"])
def test_height_observation_relative_to_the_ground(base: str) -> None:
    absolute = gym.make(f"sb3_rmbil/{base}Slope10-v0")
    rel = gym.make(f"sb3_rmbil/{base}Slope10-v0", height_obs_relative_to_ground=True)
    with_x = gym.make(
        f"sb3_rmbil/{base}Slope10-v0", height_obs_relative_to_ground=True, exclude_current_positions_from_observation=False
    )
    obs = [env.reset(seed=3)[0] for env in (absolute, rel, with_x)]
    np.testing.assert_array_equal(obs[0], obs[1])  # before the incline the ground is at 0
    x = 41.0
    ground = absolute.unwrapped.ground_height(x)
    for env in (absolute, rel, with_x):
        _set_upright(env, x, ground + 1.25)
    seen = [env.unwrapped._get_obs() for env in (absolute, rel, with_x)]
    assert seen[0][0] == pytest.approx(ground + 1.25) and seen[1][0] == pytest.approx(1.25)
    np.testing.assert_array_equal(seen[0][1:], seen[1][1:])  # only the height changes
    assert seen[2][0] == pytest.approx(x) and seen[2][1] == pytest.approx(1.25)
    step_obs = rel.step(rel.action_space.sample() * 0)[0]
    assert step_obs[0] == pytest.approx(rel.unwrapped.data.qpos[1] - rel.unwrapped.ground_height(rel.unwrapped.data.qpos[0]))
    clone = pickle.loads(pickle.dumps(rel.unwrapped))
    assert clone._height_obs_relative_to_ground


def test_pickle_round_trip_keeps_the_terrain_arguments() -> None:
    env = make_terrain_env("Walker2d", "uneven", span=0.5, terrain_seed=9, terrain_length=5.0)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.layout == env.layout and clone.layout.n_boxes == 10
    np.testing.assert_array_equal(clone.terrain_heights, env.terrain_heights)


# --- bad input ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"terrain": "uneven", "height_range": (-0.01, 0.02)}, r"0 <= low <= high"),
        ({"terrain": "uneven", "height_range": (0.03, 0.02)}, r"0 <= low <= high"),
        ({"terrain": "uneven", "height_range": (0.0,)}, r"\(low, high\)"),
        ({"terrain": "uneven", "span": 0.0}, r"span must be .*> 0"),
        ({"terrain": "uneven", "span": -1.0}, r"span must be .*> 0"),
        ({"terrain": "slope", "slope_deg": 45.0}, r"\(-45, 45\) degrees"),
        ({"terrain": "slope", "slope_deg": -50.0}, r"\(-45, 45\) degrees"),
        ({"terrain": "slope", "slope_deg": float("nan")}, r"\(-45, 45\) degrees"),
        ({"terrain": "uneven", "terrain_length": 0.0}, r"terrain_length"),
        ({"terrain": "uneven", "slope_deg": 1.0}, r"slope_deg only applies to terrain='slope'"),
        ({"terrain": "slope", "span": 1.0}, r"span only applies to terrain='uneven'"),
        ({"terrain": "stairs"}, r"Unknown terrain .*valid names are \[.flat., .slope., .uneven.\]"),
        ({"base_env": "Ant", "terrain": "uneven"}, r"Unknown base env .*valid names are \[.Hopper., .Walker2d.\]"),
    ],
)
def test_bad_input_raises_value_error(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_terrain_env(**{"base_env": "Hopper", **kwargs})


def test_bad_input_through_gym_make() -> None:
    with pytest.raises(ValueError, match=r"Unknown base env .*valid names are \[.Hopper., .Walker2d.\]"):
        gym.make("sb3_rmbil/HopperUneven-v0", base_env="Humanoid")
    with pytest.raises(ValueError, match=r"\(-45, 45\) degrees"):
        gym.make("sb3_rmbil/Walker2dSlope05-v0", slope_deg=90.0)


def test_lazy_names_match_the_terrain_module() -> None:
    # sb3_rmbil.envs lists terrain's public names itself, to stay import-light; the two lists must not drift apart.
    import sb3_rmbil.envs as envs
    from sb3_rmbil.envs import terrain

    assert set(envs._TERRAIN_NAMES) == set(terrain.__all__)
