"""Renders one picture of each goal-conditioned task (issue #17): three frames of its scripted expert's episode.

Usage (headless)::

    MUJOCO_GL=egl python -m benchmarks.render_goal_tasks [--out docs/goal_tasks] [--size 240]

Each picture is the scripted expert's deterministic episode from ``env.reset(seed=0)`` (or the next seed whose episode
ends in success) at its first step, half-way to the goal and at the step where the env first flags success, side by
side. The goal is the env's own red marker.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402

from benchmarks.render_terrains import write_png  # noqa: E402
from sb3_rmbil import goal_tasks  # noqa: E402


def render(env_id: str, size: int, seed: int = 0, max_tries: int = 20) -> tuple[np.ndarray, int]:
    """The expert's episode of ``env_id``: frames at its start, half-way to the goal and where it first reaches it.

    The episode is the first from ``reset(seed)``, ``reset(seed + 1)``, ... that ends in success (the FetchPush
    expert misses one episode in ten).

    Returns:
        The picture and the reset seed of its episode.

    Raises:
        RuntimeError: If no episode of ``max_tries`` ends in success.
    """
    expert = goal_tasks.make_expert(env_id)
    env = gym.make(env_id, render_mode="rgb_array", width=size, height=size)
    try:
        for episode_seed in range(seed, seed + max_tries):
            obs, _ = env.reset(seed=episode_seed)
            frames, reached, done, info = [np.array(env.render(), dtype=np.uint8)], None, False, {}
            while not done:
                action, _ = expert.predict(obs, deterministic=True)
                obs, _, terminated, truncated, info = env.step(action)
                frames.append(np.array(env.render(), dtype=np.uint8))
                if reached is None and goal_tasks.is_success(env_id, info):
                    reached = len(frames) - 1
                done = terminated or truncated
            if reached is not None and goal_tasks.is_success(env_id, info):
                break
        else:
            raise RuntimeError(f"the {env_id} expert reached no goal in {max_tries} episodes")
    finally:
        env.close()
    picked = [frames[0], frames[reached // 2], frames[reached]]
    for image in picked[1:]:
        image[:, :2] = 255  # white separator between frames
    return np.hstack(picked), episode_seed


def main() -> None:
    """Renders every task of :data:`sb3_rmbil.goal_tasks.GOAL_TASKS` to ``<out>/<env id>.png``."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "goal_tasks")
    parser.add_argument("--size", type=int, default=240, help="width and height of each frame, in pixels")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for env_id in goal_tasks.GOAL_TASKS:
        path = args.out / f"{env_id}.png"
        image, episode_seed = render(env_id, args.size)
        write_png(path, image)
        print(f"{env_id} -> {path} ({path.stat().st_size} bytes; reset seed {episode_seed})")


if __name__ == "__main__":
    main()
