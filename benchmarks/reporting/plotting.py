"""PNG plots of the harness's experiments (matplotlib, Agg backend; no display needed)."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

_REFERENCE_VARIANTS = ("expert", "random")

#: One colour per method in every plot; the variants of a method (gains, checkpoints) differ by marker and line.
METHOD_COLORS: dict[str, str] = {
    "rmbil": "C0",
    "mbil": "C1",
    "bc": "C2",
    "dart": "C3",
    "gail": "C4",
    "expert": "k",
    "random": "grey",
}
_VARIANT_STYLES = (("o", "-"), ("s", "--"), ("^", ":"), ("D", "-."), ("v", "-"), ("P", "--"))


def variant_style(variant: str, variants: Sequence[str]) -> dict[str, Any]:
    """Colour of ``variant``'s method, and a marker and line style that tell its method's variants apart."""
    method = variant.partition("[")[0]
    siblings = sorted((v for v in variants if v.partition("[")[0] == method), key=variant_sort_key)
    marker, line = _VARIANT_STYLES[siblings.index(variant) % len(_VARIANT_STYLES)]
    return dict(color=METHOD_COLORS.get(method, "C9"), marker=marker, ls=line)


_MULTIPLIERS = {"": 1.0, "k": 1e3, "M": 1e6}


def variant_sort_key(variant: str) -> tuple[bool, str, float, str]:
    """Sorts variants by method, then numerically by their bracket (``rmbil[K=0.1]`` < ``rmbil[K=1]`` <
    ``rmbil[K=10]``, ``gail[64k]`` < ``gail[1M]``), with the expert and random references last."""
    method, _, rest = variant.partition("[")
    match = re.search(r"([0-9.]+(?:e-?[0-9]+)?)([kM]?)", rest)
    number = float(match.group(1)) * _MULTIPLIERS[match.group(2)] if match else -1.0
    return variant in _REFERENCE_VARIANTS, method, number, rest


def _save(fig: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)


#: What :func:`plot_demos` can draw: row key of the mean, row key of the error bar, axis label.
_DEMOS_METRICS: dict[str, tuple[str, str, str]] = {
    "normalized": ("norm_mean", "norm_std", "normalized return (shipped expert 1, random 0)"),
    "success": ("success_mean", "success_seed_std", "success rate (env's flag at the last step)"),
}


def demos_series(
    rows: Sequence[dict[str, Any]], ns: Sequence[int], mean_key: str, err_key: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One variant's points on the panel's demonstration counts ``ns``: x, mean and error bar, NaN where the variant
    has no cell, so that its line breaks there instead of joining the cells on either side of a count it lacks."""
    by_n = {r["n_demos"]: r for r in rows}
    if len(by_n) != len(rows):
        raise ValueError("two rows of one variant share a number of demonstrations; give one row per count.")
    if not set(by_n) <= set(ns):
        raise ValueError(f"the variant's counts {sorted(by_n)} are not all among the panel's {list(ns)}.")
    y = np.array([by_n[n][mean_key] if n in by_n else np.nan for n in ns], dtype=float)
    err = np.array([by_n[n][err_key] if n in by_n else np.nan for n in ns], dtype=float)
    return np.asarray(ns, dtype=float), y, err


def plot_demos(rows: Sequence[dict[str, Any]], path: Path, metric: str = "normalized") -> None:
    """Normalized return (or a goal task's success rate) against the number of demonstrations, one panel per env
    (paper Fig. 3).

    Markers are the mean over every episode and seed; error bars are the std over episodes (normalized return) or
    over the seeds' rates (success). The variants are drawn slightly apart along the axis, so equal values stay
    visible, and a variant's line breaks at a count where it has no cell.
    """
    mean_key, err_key, ylabel = _DEMOS_METRICS[metric]
    envs = sorted({r["env_id"] for r in rows})
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 4.2), squeeze=False)
    for ax, env_id in zip(axes[0], envs, strict=True):
        env_rows = [r for r in rows if r["env_id"] == env_id]
        variants = sorted({r["variant"] for r in env_rows}, key=variant_sort_key)
        ns = sorted({r["n_demos"] for r in env_rows})
        for i, variant in enumerate(variants):
            x, y, err = demos_series([r for r in env_rows if r["variant"] == variant], ns, mean_key, err_key)
            dodge = 1.0 + 0.025 * (i - (len(variants) - 1) / 2)  # side by side, so equal values stay visible
            ax.errorbar(x * dodge, y, yerr=err, capsize=3, label=variant, **variant_style(variant, variants))
        ax.set_xscale("log")
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.minorticks_off()
        ax.axhline(1.0, color="k", lw=0.8, ls=":")
        ax.axhline(0.0, color="grey", lw=0.8, ls=":")
        ax.set_title(env_id)
        ax.set_xlabel("number of demonstrations")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8)
    _save(fig, path)


def plot_robustness(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """Per env and terrain: mean (marker), std (solid bar) and min-max (dashed bar) of the normalized return (Fig. 4).

    Each panel is normalized with the expert and random returns measured on its own terrain, as the table's
    ``norm. (terrain ref)`` column (the other columns' flat references put a terrain's random policy above 0).
    """
    panels = sorted({(r["env_id"], r["terrain"]) for r in rows}, key=lambda p: (p[0], p[1] != p[0], p[1]))
    envs = sorted({p[0] for p in panels})
    n_cols = max(sum(1 for p in panels if p[0] == e) for e in envs)
    fig, axes = plt.subplots(len(envs), n_cols, figsize=(4.6 * n_cols, 4.8 * len(envs)), squeeze=False)
    for ax in axes.flat:
        ax.set_visible(False)
    for i, env_id in enumerate(envs):
        for j, (_, terrain) in enumerate(p for p in panels if p[0] == env_id):
            ax = axes[i][j]
            ax.set_visible(True)
            pts = [r for r in rows if r["env_id"] == env_id and r["terrain"] == terrain]
            pts.sort(key=lambda r: variant_sort_key(r["variant"]))
            variants = [r["variant"] for r in pts]
            for k, r in enumerate(pts):
                style = variant_style(r["variant"], variants)
                lo, hi = r.get("norm_terrain_min", r["norm_min"]), r.get("norm_terrain_max", r["norm_max"])
                mean, std = r.get("norm_terrain_mean", r["norm_mean"]), r.get("norm_terrain_std", r["norm_std"])
                ax.vlines(k, lo, hi, colors=style["color"], linestyles="dashed", lw=1)
                ax.errorbar(k, mean, yerr=std, fmt=style["marker"], color=style["color"], capsize=4, lw=2)
            ax.set_xticks(range(len(pts)), [r["variant"] for r in pts], rotation=60, ha="right", fontsize=8)
            ax.axhline(1.0, color="k", lw=0.8, ls=":")
            ax.axhline(0.0, color="grey", lw=0.8, ls=":")
            ax.set_title(terrain.replace("sb3_rmbil/", "") + (" (flat)" if terrain == env_id else ""), fontsize=10)
            if j == 0:
                ax.set_ylabel(f"{env_id}: normalized return\n(expert 1, random 0 on each terrain)")
    fig.tight_layout()
    _save(fig, path)


def plot_dynamics(cells: Sequence[dict[str, Any]], path: Path) -> None:
    """``L_eval(s)`` against the prediction step, Neural ODE vs one-step MLP, one panel per env (appendix D, Fig. 9).

    Lines are the mean over held-out demonstrations and seeds (largest number of training demonstrations of each env),
    bands the min-max range.
    """
    envs = sorted({c["env_id"] for c in cells})
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 4.2), squeeze=False)
    for ax, env_id in zip(axes[0], envs, strict=True):
        group = [c for c in cells if c["env_id"] == env_id]
        n = max(c["n_demos"] for c in group)
        group = [c for c in group if c["n_demos"] == n]
        for color, model in (("C1", "node"), ("C0", "mlp")):
            curves = np.concatenate([np.asarray(c["l_eval"][model], dtype=np.float64) for c in group])
            curves = np.where(np.isfinite(curves), curves, np.nan)
            steps = np.arange(curves.shape[1])
            label = "Neural ODE (RMBIL f_theta)" if model == "node" else "one-step MLP"
            ax.plot(steps, np.nanmean(curves, axis=0), color=color, label=label)
            ax.fill_between(steps, np.nanmin(curves, axis=0), np.nanmax(curves, axis=0), color=color, alpha=0.2)
        ax.set_yscale("symlog", linthresh=1e-3)
        ax.set_title(f"{env_id} ({n} training demos)")
        ax.set_xlabel("prediction step s")
        ax.set_ylabel("L_eval(s) (normalized units)")
        ax.legend(fontsize=8)
    _save(fig, path)


def plot_dimensions(arrays: dict[str, np.ndarray], cell: dict[str, Any], path: Path, dt: float) -> None:
    """Per state dimension: demonstrated vs predicted open-loop trajectory of one held-out demonstration (D.3).

    Args:
        arrays: ``true``, ``node`` and ``mlp``, each ``(steps + 1, obs_dim)`` in raw units.
        cell: The dynamics cell (for the title).
        path: Output PNG.
        dt: Sample period (x axis in seconds).
    """
    true = arrays["true"]
    dims = true.shape[1]
    n_cols = 4
    n_rows = math.ceil(dims / n_cols)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(3.6 * n_cols, 2.4 * n_rows), squeeze=False)
    t = np.arange(len(true)) * dt
    for d, ax in enumerate(axes.flat):
        if d >= dims:
            ax.set_visible(False)
            continue
        ax.plot(t, true[:, d], color="k", lw=1.5, label="demonstration")
        ax.plot(t, arrays["node"][:, d], color="C1", lw=1, label="Neural ODE")
        ax.plot(t, arrays["mlp"][:, d], color="C0", lw=1, ls="--", label="one-step MLP")
        lo, hi = float(np.min(true[:, d])), float(np.max(true[:, d]))
        pad = max(hi - lo, 1e-3)
        ax.set_ylim(lo - pad, hi + pad)  # a diverging prediction leaves the frame instead of flattening the truth
        ax.set_title(f"obs[{d}]", fontsize=9)
        if d + n_cols >= dims:  # the lowest plot of its column
            ax.set_xlabel("time (s)", fontsize=8)
        if d == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f"{cell['env_id']}: held-out demo {cell['heldout_indices'][0]}, open loop, seed {cell['seed']}")
    fig.tight_layout(rect=(0, 0, 1, 0.97))  # keeps each title clear of the tick labels above it, below the suptitle
    _save(fig, path)


def plot_gail_curves(infos: Sequence[dict[str, Any]], normalize: Any, path: Path) -> None:
    """GAIL's return against environment steps: one line per fit, from its checkpoint evaluations.

    Args:
        infos: GAIL fit infos (``checkpoints`` with ``steps`` and ``eval_returns``).
        normalize: ``normalize(env_id, returns)`` -> normalized returns (the tables' reference).
        path: The PNG to write.
    """
    envs = sorted({i["env_id"] for i in infos})
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 4.2), squeeze=False)
    for ax, env_id in zip(axes[0], envs, strict=True):
        runs = sorted((i for i in infos if i["env_id"] == env_id), key=lambda i: (i["n_demos"], i["seed"]))
        counts = sorted({i["n_demos"] for i in runs})
        for info in runs:
            steps = [c["steps"] for c in info["checkpoints"]]
            values = [float(np.mean(normalize(env_id, np.array(c["eval_returns"])))) for c in info["checkpoints"]]
            k = counts.index(info["n_demos"])
            first = info["seed"] == min(i["seed"] for i in runs if i["n_demos"] == info["n_demos"])
            label = f"{info['n_demos']} demos" if first else None
            ax.plot(steps, values, color=f"C{k}", marker=".", lw=1, label=label)
        ax.axhline(1.0, color="k", lw=0.8, ls=":")
        ax.axhline(0.0, color="grey", lw=0.8, ls=":")
        ax.set_title(f"GAIL on {env_id} (one line per seed)")
        ax.set_xlabel("environment steps of training")
        ax.set_ylabel("normalized return (shipped expert 1, random 0)\non the checkpoint-selection episodes")
        ax.legend(fontsize=8)
    _save(fig, path)
