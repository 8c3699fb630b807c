"""Shipped expert demonstrations (50 episodes per env and kind) and reference returns.

Files under ``sb3_rmbil/data/demos/``:

* ``<env_id>_stochastic.npz``: actions sampled from the expert's Gaussian (as in the original GAIL experiments), the
  recorded action being the executed one (clipped to the action space);
* ``<env_id>_deterministic.npz``: the expert's mean action;
* ``<env_id>_reference.json``: expert / uniform-random returns (termination honoured and ignored), the demos' own
  returns, the seeds used and rejected, and how the expert was trained.

Each ``.npz`` (written with ``np.savez_compressed``, read with ``allow_pickle=False``) holds ``obs``
``(n, T + 1, obs_dim)``, ``acts`` ``(n, T, act_dim)``, ``rews`` ``(n, T)`` (float32) and ``seeds`` ``(n,)`` (the
``env.reset(seed=...)`` of each episode), with ``T`` the env's time limit (1000 for the MuJoCo benchmarks). Only
successful episodes are kept: those that ran to the time limit without terminating, or, on a task whose goal ends the
episode (``MountainCarContinuous-v0`` of the zoo, :mod:`sb3_rmbil.zoo`), those that reached it. Episodes of
different lengths are padded and their lengths stored as ``lengths`` ``(n,)``; :func:`load` cuts the padding off.
The goal-conditioned tasks of gymnasium-robotics (:mod:`sb3_rmbil.goal_tasks`) have ``Dict`` observations: one array
``obs__<key>`` per key (``observation``, ``achieved_goal``, ``desired_goal``) instead of ``obs``, loaded as imitation's
``DictObs``; an episode is kept when the env says success at its last step.

Why two kinds: with deterministic demonstrations the action is a function of the state, so a dynamics model learned
from them cannot tell what an action does on its own; the stochastic ones excite the dynamics.

:func:`to_minari` and :func:`from_minari` write and read Farama's Minari datasets (the ``minari`` extra).

Regenerate (bit for bit) with ``python -m benchmarks.experts.make_demos --env Hopper-v4`` (``--check`` compares instead).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from imitation.data import types
from imitation.data.types import TrajectoryWithRew

from sb3_rmbil.registry import Registry

DEMOS_DIR = Path(__file__).resolve().parent / "data" / "demos"
"""Folder holding the shipped demonstrations and reference returns."""

KINDS: Registry[str] = Registry(
    "demonstration kind",
    {"stochastic": "actions sampled from the expert's Gaussian", "deterministic": "the expert's mean actions"},
)
"""Valid demonstration kinds."""

TERMINATIONS: Registry[str] = Registry("termination", {"honoured": "terminate", "ignored": "ignore_termination"})
"""Valid ``termination`` arguments of :func:`normalize_return`, with the key of their reference returns."""

EPISODE_LENGTH = 1000
"""Time limit of the MuJoCo benchmarks' shipped demonstrations (the zoo's follow their env's)."""


def demo_path(env_id: str, kind: str) -> Path:
    """Path of the shipped ``.npz`` for ``env_id`` and ``kind`` (it may not exist)."""
    return DEMOS_DIR / f"{env_id}_{kind}.npz"


def reference_path(env_id: str) -> Path:
    """Path of the shipped reference-returns JSON for ``env_id`` (it may not exist)."""
    return DEMOS_DIR / f"{env_id}_reference.json"


def _scan_registry() -> dict[str, dict[str, Path]]:
    if not DEMOS_DIR.is_dir():
        return {}
    out: dict[str, dict[str, Path]] = {}
    for ref in sorted(DEMOS_DIR.glob("*_reference.json")):
        env_id = ref.name[: -len("_reference.json")]
        files = {kind: demo_path(env_id, kind) for kind in KINDS}
        if all(p.is_file() for p in files.values()):
            out[env_id] = files
    return out


DEMOS: dict[str, dict[str, Path]] = _scan_registry()
"""Registry of shipped demonstrations: env id -> kind -> ``.npz`` path (only envs with every kind and the JSON)."""


def shipped_envs() -> list[str]:
    """Env ids with shipped demonstrations (both kinds and reference returns).

    Returns:
        Sorted list of env ids.
    """
    return sorted(DEMOS)


def _check_env(env_id: str) -> None:
    if env_id not in DEMOS:
        raise ValueError(f"No shipped demonstrations for {env_id!r}; shipped envs: {shipped_envs()}")


def load_arrays(env_id: str, kind: str = "stochastic") -> dict[str, np.ndarray]:
    """Raw arrays of the shipped demonstrations.

    Args:
        env_id: Gymnasium id, e.g. ``"Hopper-v4"``.
        kind: ``"stochastic"`` or ``"deterministic"``.

    Returns:
        ``{"obs", "acts", "rews", "seeds"}`` arrays (see the module docstring).

    Raises:
        ValueError: Unknown env or kind.
    """
    _check_env(env_id)
    KINDS.check(kind)
    with np.load(DEMOS[env_id][kind], allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def load(env_id: str, n_episodes: int | None = 10, kind: str = "stochastic") -> list[TrajectoryWithRew]:
    """Load shipped expert demonstrations as imitation trajectories.

    Each trajectory has ``obs`` float32 ``(T + 1, obs_dim)`` (final observation included), ``acts`` float32
    ``(T, act_dim)``, ``rews`` float32 ``(T,)``, ``infos=None`` and ``terminal=True``: the episodes end at the time
    limit (``T`` = 1000 on the MuJoCo benchmarks), which imitation's own rollout collector also records as
    ``terminal=True``, or at their goal.

    Args:
        env_id: Gymnasium id, e.g. ``"Hopper-v4"``.
        n_episodes: Number of episodes (the first ones); ``None`` for all.
        kind: ``"stochastic"`` (default) or ``"deterministic"``.

    Returns:
        List of :class:`imitation.data.types.TrajectoryWithRew`.

    Raises:
        ValueError: Unknown env or kind, or more episodes asked for than are shipped.
    """
    arrays = load_arrays(env_id, kind)
    n_shipped = len(arrays["seeds"])
    if n_episodes is None:
        n_episodes = n_shipped
    if n_episodes < 0:
        raise ValueError(f"n_episodes must be >= 0 or None, got {n_episodes}")
    if n_episodes > n_shipped:
        raise ValueError(
            f"Asked for {n_episodes} episodes but there are only {n_shipped} shipped episodes for {env_id} ({kind}): "
            f"pass n_episodes <= {n_shipped}. To make more, roll out sb3_rmbil.experts.load({env_id!r}) with "
            "imitation.data.rollout.rollout (the generator of the shipped files is benchmarks/experts/make_demos.py "
            "in the source repository)."
        )
    lengths = arrays.get("lengths", np.full(n_shipped, arrays["acts"].shape[1]))
    dict_keys = [k[len("obs__") :] for k in arrays if k.startswith("obs__")]

    def observations(i: int, n: int) -> np.ndarray | types.DictObs:
        if dict_keys:
            return types.DictObs({key: arrays[f"obs__{key}"][i, : n + 1] for key in dict_keys})
        return arrays["obs"][i, : n + 1]

    return [
        TrajectoryWithRew(
            obs=observations(i, n), acts=arrays["acts"][i, :n], infos=None, terminal=True, rews=arrays["rews"][i, :n]
        )
        for i, n in zip(range(n_episodes), lengths[:n_episodes], strict=True)
    ]


def reference_returns(env_id: str) -> dict[str, Any]:
    """Reference returns and provenance for ``env_id``.

    Args:
        env_id: Gymnasium id.

    Returns:
        The parsed JSON: ``returns[policy][termination]`` with ``policy`` in ``{"expert", "random"}`` and
        ``termination`` in ``{"terminate", "ignore_termination"}``, each ``{"mean", "std", "min", "max", ...}``;
        ``demos[kind]`` (returns, seeds, rejected seeds); ``expert`` (training run info).

    Raises:
        ValueError: Unknown env.
    """
    _check_env(env_id)
    with open(reference_path(env_id)) as f:
        return json.load(f)


def normalize_return(env_id: str, R: float | np.ndarray, termination: str = "honoured") -> float | np.ndarray:
    """Normalised return ``(R - R_random) / (R_expert - R_random)`` (0: random policy, 1: expert).

    Args:
        env_id: Gymnasium id.
        R: Return(s) to normalise.
        termination: ``"honoured"`` (episodes end when unhealthy) or ``"ignored"``.

    Returns:
        The normalised return(s).

    Raises:
        ValueError: Unknown env or termination.
    """
    key = TERMINATIONS.get(termination)
    ref = reference_returns(env_id)["returns"]
    if key not in ref["expert"]:
        raise ValueError(
            f"{env_id} has no reference return with termination {termination!r}: its termination cannot be switched off "
            f"(use termination='honoured')."
        )
    r_exp, r_rand = ref["expert"][key]["mean"], ref["random"][key]["mean"]
    out = (np.asarray(R, dtype=np.float64) - r_rand) / (r_exp - r_rand)
    return float(out) if np.ndim(out) == 0 else out


# ---------------------------------------------------------------------------------------------------------- Minari
def _minari() -> Any:
    try:
        import minari
    except ImportError:
        raise ImportError('Minari datasets need the minari extra: pip install "sb3_rmbil[minari]"') from None
    return minari


def _obs_to_buffer(obs: Any) -> Any:
    return {k: np.asarray(v) for k, v in obs.items()} if isinstance(obs, types.DictObs) else np.asarray(obs)


def _obs_from_episode(obs: Any) -> Any:
    return types.DictObs({k: np.asarray(v) for k, v in obs.items()}) if isinstance(obs, dict) else np.asarray(obs)


def to_minari(
    trajectories: Sequence[types.Trajectory],
    env_id: str,
    dataset_id: str,
    *,
    algorithm_name: str | None = None,
    author: str | None = None,
) -> Any:
    """Writes ``trajectories`` as a new local Minari dataset (under ``MINARI_DATASETS_PATH``, else ``~/.minari``).

    Nothing is rolled out and nothing is downloaded: the dataset holds exactly these episodes. Rewards are the
    trajectories' own (zeros for a plain ``Trajectory``); the last step is a termination if ``traj.terminal``, else a
    truncation.

    Example:
        >>> demos.to_minari(demos.load("Hopper-v4", 50), "Hopper-v4", "hopper-sb3rmbil-stochastic-v0")

    Args:
        trajectories: imitation trajectories (flat or ``DictObs`` observations).
        env_id: The Gymnasium id they come from (the dataset records its spec and spaces).
        dataset_id: A new Minari id, ``(env_name-)(dataset_name)(-v(version))``.
        algorithm_name: Recorded in the dataset's metadata.
        author: Recorded in the dataset's metadata.

    Returns:
        The ``minari.MinariDataset``.

    Raises:
        FileExistsError: If a local dataset ``dataset_id`` exists (it is never overwritten).
        ValueError: For no trajectories.
    """
    minari = _minari()
    from minari.storage.datasets_root_dir import get_dataset_path

    if not trajectories:
        raise ValueError("to_minari: no trajectories to write.")
    if Path(get_dataset_path(dataset_id)).exists():
        raise FileExistsError(f"A Minari dataset {dataset_id!r} exists already; it is never overwritten. Pick a new id.")
    buffer = []
    for traj in trajectories:
        T = len(traj.acts)
        rews = np.asarray(traj.rews) if isinstance(traj, types.TrajectoryWithRew) else np.zeros(T)
        last = np.zeros(T, dtype=bool)
        last[-1] = True
        buffer.append(
            dict(
                observations=_obs_to_buffer(traj.obs),
                actions=np.asarray(traj.acts),
                rewards=rews,
                terminations=last & bool(traj.terminal),
                truncations=last & (not traj.terminal),
            )
        )
    with warnings.catch_warnings():  # minari asks for optional metadata (permalink, e-mail...) in five warnings
        warnings.filterwarnings("ignore", message=".* is set to None", category=UserWarning)
        return minari.create_dataset_from_buffers(
            dataset_id, buffer, env=env_id, algorithm_name=algorithm_name or "sb3_rmbil", author=author
        )


def from_minari(dataset: str | Any) -> list[types.TrajectoryWithRew]:
    """The episodes of a local Minari dataset as imitation trajectories (what ``RMBIL(...)`` takes).

    Example:
        >>> model = RMBIL(demos.from_minari("hopper-sb3rmbil-stochastic-v0"), sample_period=0.008).learn()

    Args:
        dataset: A ``minari.MinariDataset``, or the id of a local dataset (loaded with ``minari.load_dataset``; no
            download is attempted).

    Returns:
        One ``TrajectoryWithRew`` per episode, in the dataset's order; ``DictObs`` observations for dict spaces.
    """
    minari = _minari()
    data = minari.load_dataset(dataset) if isinstance(dataset, str) else dataset
    return [
        types.TrajectoryWithRew(
            obs=_obs_from_episode(ep.observations),
            acts=np.asarray(ep.actions),
            infos=None,
            terminal=bool(np.asarray(ep.terminations)[-1]),
            rews=np.asarray(ep.rewards),
        )
        for ep in data.iterate_episodes()
    ]
