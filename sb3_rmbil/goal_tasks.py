"""Scripted experts for the goal-conditioned tasks of gymnasium-robotics (issue #17).

The tasks have ``Dict`` observations (``observation``, ``achieved_goal``, ``desired_goal``) and end by time limit;
success is the env's own ``info["is_success"]`` (Fetch) or ``info["success"]`` (PointMaze) at the last step. Each
expert is a closed-form controller on the observation, an SB3 :class:`~stable_baselines3.common.policies.BasePolicy`
over the env's ``Dict`` space (so ``predict`` takes the env's observations), with Gaussian exploration noise of
``noise_std`` for ``deterministic=False`` and :meth:`ScriptedGoalExpert.sample`:

* ``FetchReach-v2``: a Cartesian P-controller of the gripper to the goal;
* ``FetchPush-v2``: a grasp-free push: fly above a point behind the block (on the far side from the goal), descend,
  push through toward the goal; the gripper stays closed;
* ``PointMaze_UMaze-v3`` and ``PointMaze_Medium-v3``: a PD law toward the next cell centre of the shortest path
  (breadth-first search on the maze's grid), the goal itself once in the goal's neighbour cell.

The envs come from gymnasium-robotics (the ``robotics`` extra); this module only makes them with ``gym.make``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from sb3_rmbil.registry import Registry
from sb3_rmbil.zoo import AnalyticExpert

Obs = dict[str, np.ndarray]


class ScriptedGoalExpert(AnalyticExpert):
    """A scripted controller over a goal-conditioned ``Dict`` observation: ``u = clip(mean + noise_std * eps)``.

    The zoo's :class:`~sb3_rmbil.zoo.AnalyticExpert` (noise, ``sample``), with the controller in numpy on one
    observation: subclasses implement :meth:`mean_action` for one dict observation.

    Args:
        env_id: The gymnasium-robotics id whose spaces the policy takes.
        noise_std: Standard deviation of the Gaussian exploration noise.
    """

    @staticmethod
    def _make_env(env_id: str) -> gym.Env:
        try:
            return gym.make(env_id)
        except gym.error.Error as err:  # NameNotFound / NamespaceNotFound without gymnasium-robotics
            raise ImportError(f'{env_id} comes from gymnasium-robotics: pip install "sb3_rmbil[robotics]" ({err})') from None

    def mean_action(self, obs: Obs) -> np.ndarray:  # type: ignore[override]
        """The controller's action for one observation (before clipping)."""
        raise NotImplementedError

    def _batch_mean(self, observation: Any) -> th.Tensor:
        obs = {k: v.detach().cpu().double().numpy() for k, v in observation.items()}
        n = len(next(iter(obs.values())))
        means = [self.mean_action({k: v[i] for k, v in obs.items()}) for i in range(n)]
        return th.as_tensor(np.stack(means).astype(np.float32))

    def distribution_params(self, observation: Obs) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[override]
        """Mean action and noise standard deviation for one observation."""
        mean = np.asarray(self.mean_action(observation), dtype=np.float32)
        return mean, np.full_like(mean, self.noise_std)


class FetchReachExpert(ScriptedGoalExpert):
    """``a = clip(k (goal - gripper))`` for ``FetchReach-v2`` (the gripper command stays 0).

    Args:
        noise_std: Exploration noise.
        k: Proportional gain (one action unit moves the gripper about 5 cm).
    """

    def __init__(self, noise_std: float = 0.2, k: float = 10.0) -> None:
        super().__init__("FetchReach-v2", noise_std)
        self.k = float(k)

    def mean_action(self, obs: Obs) -> np.ndarray:
        action = np.zeros(4)
        action[:3] = np.clip(self.k * (obs["desired_goal"] - obs["observation"][:3]), -1.0, 1.0)
        return action


class FetchPushExpert(ScriptedGoalExpert):
    """A grasp-free push for ``FetchPush-v2`` (stateless: the phase is read from the geometry at every step).

    With ``d`` the unit direction from the block to the goal in the table plane: if the gripper is low and behind the
    block (along ``d``) and lined up with it, push to 3 cm short of the goal; if it is over the point 6 cm behind the
    block, descend to the block's height; if it is low and near the block elsewhere, rise first; otherwise fly to
    10 cm above that point. The gripper is kept closed.

    Args:
        noise_std: Exploration noise.
        k: Proportional gain toward each phase's target.
    """

    def __init__(self, noise_std: float = 0.2, k: float = 10.0) -> None:
        super().__init__("FetchPush-v2", noise_std)
        self.k = float(k)

    def mean_action(self, obs: Obs) -> np.ndarray:
        o = obs["observation"]
        grip, block, goal = o[:3], o[3:6], obs["desired_goal"]
        d = goal[:2] - block[:2]
        d = d / max(float(np.linalg.norm(d)), 1e-6)
        rel = grip[:2] - block[:2]
        along = float(rel @ d)
        lateral = float(np.linalg.norm(rel - along * d))
        behind, z = block[:2] - 0.06 * d, block[2]
        if along < -0.01 and lateral < 0.03 and grip[2] < z + 0.025:
            target = np.array([*(goal[:2] - 0.03 * d), z])
        elif np.linalg.norm(grip[:2] - behind) < 0.02:
            target = np.array([*behind, z])
        elif grip[2] < z + 0.05 and np.linalg.norm(rel) < 0.08:
            target = np.array([*grip[:2], z + 0.1])
        else:
            target = np.array([*behind, z + 0.1])
        action = np.full(4, -1.0)
        action[:3] = np.clip(self.k * (target - grip), -1.0, 1.0)
        return action


def shortest_path(maze_map: list[list[int]], start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
    """Cells from ``start`` to ``goal`` (both included) by breadth-first search over the free cells (not 1).

    Raises:
        ValueError: If ``goal`` cannot be reached from ``start``.
    """
    rows, cols = len(maze_map), len(maze_map[0])
    previous: dict[tuple[int, int], tuple[int, int] | None] = {start: None}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if cell == goal:
            break
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nxt = (cell[0] + dr, cell[1] + dc)
            if 0 <= nxt[0] < rows and 0 <= nxt[1] < cols and maze_map[nxt[0]][nxt[1]] != 1 and nxt not in previous:
                previous[nxt] = cell
                queue.append(nxt)
    if goal not in previous:
        raise ValueError(f"cell {goal} cannot be reached from {start}")
    path, step = [], goal
    while step is not None:
        path.append(step)
        step = previous[step]
    return path[::-1]


class PointMazeExpert(ScriptedGoalExpert):
    """A waypoint PD law for the PointMaze tasks: ``a = clip(kp (w - p) - kd v)``.

    ``w`` is the centre of the next cell on the shortest path to the goal's cell, or the goal itself once the point
    is in that cell or its neighbour on the path.

    Args:
        env_id: ``PointMaze_UMaze-v3`` or ``PointMaze_Medium-v3`` (any PointMaze map works).
        noise_std: Exploration noise.
        kp: Proportional gain.
        kd: Derivative gain.
    """

    def __init__(self, env_id: str = "PointMaze_UMaze-v3", noise_std: float = 0.2, kp: float = 10.0, kd: float = 1.0):
        super().__init__(env_id, noise_std)
        self.kp, self.kd = float(kp), float(kd)

    def _setup(self, env: gym.Env) -> None:
        self._maze = env.unwrapped.maze

    def mean_action(self, obs: Obs) -> np.ndarray:
        pos, vel, goal = obs["observation"][:2], obs["observation"][2:4], obs["desired_goal"]
        cell = tuple(int(i) for i in self._maze.cell_xy_to_rowcol(pos))
        goal_cell = tuple(int(i) for i in self._maze.cell_xy_to_rowcol(goal))
        path = shortest_path(self._maze.maze_map, cell, goal_cell)
        target = goal if len(path) <= 2 else self._maze.cell_rowcol_to_xy(np.array(path[1]))
        return np.clip(self.kp * (target - pos) - self.kd * vel, -1.0, 1.0)


@dataclass(frozen=True)
class GoalTask:
    """One goal-conditioned task.

    Attributes:
        make: Builds the expert with its default exploration noise.
        success_key: The ``info`` key that says whether the goal is reached.
    """

    make: Callable[[], ScriptedGoalExpert]
    success_key: str


#: The goal-conditioned tasks by env id.
GOAL_TASKS: Registry[GoalTask] = Registry(
    "goal-conditioned task",
    {
        "FetchReach-v2": GoalTask(FetchReachExpert, "is_success"),
        "FetchPush-v2": GoalTask(FetchPushExpert, "is_success"),
        "PointMaze_UMaze-v3": GoalTask(lambda: PointMazeExpert("PointMaze_UMaze-v3"), "success"),
        "PointMaze_Medium-v3": GoalTask(lambda: PointMazeExpert("PointMaze_Medium-v3"), "success"),
    },
)


def make_expert(env_id: str) -> ScriptedGoalExpert:
    """The scripted expert of ``env_id``, with its default exploration noise.

    Raises:
        ValueError: For an env that is not in :data:`GOAL_TASKS`, naming those that are.
        ImportError: Without gymnasium-robotics.
    """
    return GOAL_TASKS.get(env_id).make()


def is_success(env_id: str, info: dict[str, Any]) -> bool:
    """Whether ``info`` (of an env step of ``env_id``) says that the goal is reached."""
    return bool(info[GOAL_TASKS.get(env_id).success_key])
