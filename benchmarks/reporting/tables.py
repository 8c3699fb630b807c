"""The harness's summaries: per-episode CSV, and the Markdown tables of the three experiments."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from benchmarks.reporting import plotting


def to_csv(records: list[dict[str, Any]]) -> str:
    """Records as CSV text (pandas), columns in first-seen order."""
    import pandas as pd

    return pd.DataFrame.from_records(records).to_csv(index=False)


def markdown_table(rows: list[dict[str, Any]], columns: list[tuple[str, str]]) -> str:
    """A GitHub Markdown table of ``rows`` with ``(header, key or format function)`` columns."""
    lines = ["| " + " | ".join(h for h, _ in columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for row in rows:
        cells = [fmt(row) if callable(fmt) else str(row.get(fmt, "")) for _, fmt in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _n(value: float, digits: int = 0) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:,.{digits}f}"


_COST_COLUMNS: list[tuple[str, Any]] = [
    ("fit wall-clock (s)", lambda r: _n(r["fit_seconds"], 0)),
    ("env steps (train)", lambda r: _n(r["env_steps"])),
    ("env steps (ckpt eval)", lambda r: _n(r["checkpoint_eval_env_steps"])),
    ("expert queries", lambda r: _n(r["expert_queries"])),
    ("predict (us)", lambda r: _n(r["predict_us"], 0)),
]


#: The raw-return, count and cost columns that end the demos and robustness tables.
_RETURN_AND_COST_COLUMNS: list[tuple[str, Any]] = [
    ("return", lambda r: f"{r['raw_mean']:.0f} +/- {r['raw_std']:.0f}"),
    ("seeds x episodes", lambda r: f"{r['n_seeds']} x {r['n_episodes'] // max(r['n_seeds'], 1)}"),
    *_COST_COLUMNS,
]


def aggregate(cells: list[dict], records: list[dict], group: tuple[str, ...]) -> list[dict[str, Any]]:
    """One row per ``group`` value: normalized and raw return statistics, plus the mean fit costs over seeds."""
    by: dict[tuple, list[dict]] = {}
    for r in records:
        by.setdefault(tuple(r[g] for g in group), []).append(r)
    fits: dict[tuple, list[dict]] = {}
    for c in cells:
        for variant in c["variants"]:
            key = tuple({**c, "variant": variant}.get(g) for g in group)
            fits.setdefault(key, []).append(c.get("fit", {}))
    rows = []
    for key, recs in sorted(by.items(), key=lambda kv: tuple(str(k) for k in kv[0])):
        norm = np.array([r["normalized"] for r in recs])
        raw = np.array([r["return"] for r in recs])
        seed_means = [np.mean([r["normalized"] for r in recs if r["seed"] == s]) for s in sorted({r["seed"] for r in recs})]
        row: dict[str, Any] = dict(zip(group, key, strict=True))
        row.update(
            method=recs[0]["method"],
            norm_mean=float(norm.mean()),
            norm_std=float(norm.std()),
            norm_min=float(norm.min()),
            norm_max=float(norm.max()),
            seed_std=float(np.std(seed_means)),
            raw_mean=float(raw.mean()),
            raw_std=float(raw.std()),
            n_seeds=len(seed_means),
            n_episodes=len(recs),
        )
        if "success" in recs[0]:  # goal-conditioned tasks
            seed_rates = [np.mean([r["success"] for r in recs if r["seed"] == s]) for s in sorted({r["seed"] for r in recs})]
            row.update(
                success_mean=float(np.mean([r["success"] for r in recs])),
                success_seed_std=float(np.std(seed_rates)),
                success_seed_min=float(np.min(seed_rates)),
            )
        if "normalized_measured" in recs[0]:
            row["norm_measured_mean"] = float(np.mean([r["normalized_measured"] for r in recs]))
        if "normalized_terrain" in recs[0]:
            terrain = np.array([r["normalized_terrain"] for r in recs])
            row.update(
                norm_terrain_mean=float(terrain.mean()),
                norm_terrain_std=float(terrain.std()),
                norm_terrain_min=float(terrain.min()),
                norm_terrain_max=float(terrain.max()),
            )
        if "fell" in recs[0]:  # the robustness experiment: nan where a cell predates the record
            row["no_fall"] = 1.0 - float(np.mean([r["fell"] for r in recs]))
            row["distance_mean"] = float(np.mean([r["distance"] for r in recs]))
        costs = fits.get(key, [])
        for k in ("fit_seconds", "env_steps", "expert_queries", "checkpoint_eval_env_steps"):
            values = [f[k] for f in costs if k in f]
            row[k] = float(np.mean(values)) if values else (0.0 if k != "fit_seconds" else float("nan"))
        lat = [f["predict_us"] for f in costs if "predict_us" in f]
        row["predict_us"] = float(np.median(lat)) if lat else float("nan")
        rows.append(row)
    return rows


def _env_demos_variant(row: dict[str, Any]) -> tuple:
    """Sort key of the demos tables: env, number of demonstrations, then :func:`plotting.variant_sort_key`."""
    return row["env_id"], row["n_demos"], plotting.variant_sort_key(row["variant"])


def demos_markdown(rows: list[dict[str, Any]]) -> str:
    """The demos-sweep table."""
    head = (
        "# Demonstrations sweep (paper Fig. 3)\n\n"
        "Normalized return `(R - R_random) / (R_expert - R_random)` with the shipped references (termination honoured), "
        "deterministic policies. `mean +/- std` pools every evaluation episode of every training seed; `seed std` is the "
        "std of the per-seed means (`-` with one seed). `gail` is the best of its checkpoints (selected with returns on "
        "separate evaluation episodes of the training env, whose steps are the `ckpt eval` column), `gail[<budget>]` its "
        "last checkpoint. RMBIL variants are one fit "
        "evaluated at several `K_n`. Costs are means over seeds; `predict` is the median latency of one `predict` on one "
        "observation.\n\n"
    )
    columns: list[tuple[str, Any]] = [
        ("env", "env_id"),
        ("method", "variant"),
        ("demos", "n_demos"),
        ("normalized mean +/- std", lambda r: f"{r['norm_mean']:.3f} +/- {r['norm_std']:.3f}"),
        ("seed std", lambda r: f"{r['seed_std']:.3f}" if r["n_seeds"] > 1 else "-"),
        *_RETURN_AND_COST_COLUMNS,
    ]
    if any("success_mean" in r for r in rows):
        head += (
            "Goal-conditioned tasks add `success rate`: the share of episodes whose last step has the env's own success "
            "flag, over every episode of every seed, with the worst seed's rate in brackets.\n\n"
        )
        columns.insert(
            4,
            (
                "success rate (worst seed)",
                lambda r: f"{r['success_mean']:.2f} ({r['success_seed_min']:.2f})" if "success_mean" in r else "-",
            ),
        )
    rows = sorted(rows, key=_env_demos_variant)
    return head + markdown_table(rows, columns)


def robustness_markdown(rows: list[dict[str, Any]], measured: dict[str, dict[str, float]]) -> str:
    """The robustness table."""
    refs = "; ".join(
        f"{env}: expert {v.get('expert', math.nan):.0f}, random {v.get('random', math.nan):.0f}" for env, v in measured.items()
    )
    head = (
        "# Robustness (paper Fig. 4)\n\n"
        "Every episode runs its full length with termination ignored (`sb3_rmbil.envs.IgnoreTermination`: a fallen "
        "robot keeps the +1 healthy bonus, as the paper's v2 envs did). `normalized` uses the shipped `ignored` "
        "reference of the flat env (`sb3_rmbil.demos.normalize_return(..., 'ignored')`, measured with "
        "`terminate_when_unhealthy=False`, i.e. *without* the bonus once fallen); `norm. (measured ref)` uses the expert "
        f"and random policies measured here on the flat env under the learners' protocol ({refs}); "
        "`norm. (terrain ref)` those measured on the same terrain (the plot's normalization). `no fall` is the share "
        "of episodes in which the env never signalled a termination (a fall), `distance (m)` the mean distance "
        "`info['x_position']` moved from an episode's first step to its last (`-` in cells made before they were "
        "recorded). "
        "`gail` is the best checkpoint, `gail[<budget>]` the checkpoint at that many training steps. "
        "Costs are those of the fits (means over seeds).\n\n"
    )
    columns: list[tuple[str, Any]] = [
        ("env", "env_id"),
        ("terrain", "terrain"),
        ("method", "variant"),
        ("normalized mean", lambda r: f"{r['norm_mean']:.3f}"),
        ("std", lambda r: f"{r['norm_std']:.3f}"),
        ("min", lambda r: f"{r['norm_min']:.3f}"),
        ("max", lambda r: f"{r['norm_max']:.3f}"),
        ("norm. (measured ref)", lambda r: f"{r.get('norm_measured_mean', math.nan):.3f}"),
        ("norm. (terrain ref)", lambda r: f"{r.get('norm_terrain_mean', math.nan):.3f}"),
        ("no fall", lambda r: _n(r.get("no_fall", math.nan), 2)),
        ("distance (m)", lambda r: _n(r.get("distance_mean", math.nan), 1)),
        *_RETURN_AND_COST_COLUMNS,
    ]
    rows = sorted(
        rows, key=lambda r: (r["env_id"], r["terrain"] != r["env_id"], r["terrain"], plotting.variant_sort_key(r["variant"]))
    )
    return head + markdown_table(rows, columns)


def dynamics_markdown(cells: list[dict[str, Any]]) -> str:
    """The dynamics table: ``L_eval`` at a few horizons, mean +/- std over held-out demonstrations and seeds."""
    head = (
        "# Dynamics accuracy (appendix D)\n\n"
        "Open-loop prediction from the initial state of each held-out demonstration under its recorded actions. "
        "`L_eval(s) = 1/n sum_{i<=s} ||x_hat_i - x_e_i||^2` in normalized state units, `n` the horizon. "
        "`node`: RMBIL's Neural ODE after `train_dynamics`; `mlp`: one-step MLP of the same hidden size fitted on "
        "`L(tau=1)` with the same data and schedule.\n\n"
    )
    rows = []
    by: dict[tuple, list[dict]] = {}
    for c in cells:
        by.setdefault((c["env_id"], c["n_demos"]), []).append(c)
    for (env_id, n), group in sorted(by.items()):
        steps = group[0]["steps"]
        marks = sorted({s for s in (10, 50, 100, steps) if s <= steps})
        for model_name in ("node", "mlp"):
            curves = np.concatenate([np.asarray(c["l_eval"][model_name]) for c in group])
            row = dict(env_id=env_id, n_demos=n, model=model_name, n=len(curves))
            for s in marks:
                row[f"L({s})"] = f"{np.mean(curves[:, s]):.4g} +/- {np.std(curves[:, s]):.2g}"
            row["fit (s)"] = _n(
                float(np.mean([c["node_fit"]["seconds"] if model_name == "node" else c["mlp_fit"]["seconds"] for c in group])),
                1,
            )
            rows.append(row)
    keys = [k for k in rows[0] if k.startswith("L(")] if rows else []
    columns: list[tuple[str, Any]] = [
        ("env", "env_id"),
        ("train demos", "n_demos"),
        ("model", "model"),
        ("held-out x seeds", "n"),
        *[(f"L_eval{k[1:]}", k) for k in keys],
        ("fit (s)", "fit (s)"),
    ]
    return head + markdown_table(rows, columns)


def mcnemar_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value of paired binary outcomes: the binomial test of ``only_a`` successes of A
    where B failed against ``only_b`` the other way round, with probability 1/2 under equal success rates."""
    m = only_a + only_b
    if m == 0:
        return 1.0
    tail = sum(math.comb(m, i) for i in range(min(only_a, only_b) + 1)) / 2**m
    return min(1.0, 2.0 * tail)


def paired_success_rows(records: list[dict[str, Any]], baseline: str = "bc") -> list[dict[str, Any]]:
    """Each variant against ``baseline`` on the same evaluation episodes, per env and number of demonstrations.

    Episode ``i`` of a training seed's cell is paired with episode ``i`` of the baseline's cell of that seed: the same
    reset seeds, and, as every episode of both runs to the same length, the same order of episodes. Pairs are only
    formed where that holds; an env and count whose episodes differ in length is left out.

    Returns:
        One row per (env, demos, variant): episodes paired, each side's successes, the episodes only one side
        succeeds in, and the exact McNemar p-value of the difference.
    """
    outcome: dict[tuple, dict[tuple, tuple[bool, int]]] = {}
    for r in records:
        if "success" in r:
            key = (r["env_id"], r["n_demos"], r["variant"])
            outcome.setdefault(key, {})[(r["seed"], r["eval_seed"], r["episode"])] = (bool(r["success"]), r["length"])
    rows = []
    for (env_id, n_demos, variant), episodes in outcome.items():
        base = outcome.get((env_id, n_demos, baseline))
        if variant == baseline or base is None:
            continue
        keys = sorted(set(episodes) & set(base))
        if not keys or len({episodes[k][1] for k in keys} | {base[k][1] for k in keys}) != 1:
            continue
        only_v = sum(episodes[k][0] and not base[k][0] for k in keys)
        only_b = sum(base[k][0] and not episodes[k][0] for k in keys)
        rows.append(
            dict(
                env_id=env_id,
                n_demos=n_demos,
                variant=variant,
                baseline=baseline,
                n_pairs=len(keys),
                successes=sum(episodes[k][0] for k in keys),
                baseline_successes=sum(base[k][0] for k in keys),
                only_variant=only_v,
                only_baseline=only_b,
                p_value=mcnemar_p(only_v, only_b),
            )
        )
    return sorted(rows, key=_env_demos_variant)


def paired_success_markdown(rows: list[dict[str, Any]]) -> str:
    """The table of :func:`paired_success_rows`."""
    head = (
        "# Success against the baseline on the same episodes\n\n"
        "Each method's evaluation episodes paired with the baseline's (same training seed, same reset seeds, "
        "fixed-length episodes). `only` counts the pairs one side wins; `p` is the exact two-sided McNemar test of "
        "equal success rates on those pairs.\n\n"
    )
    columns: list[tuple[str, Any]] = [
        ("env", "env_id"),
        ("demos", "n_demos"),
        ("method", "variant"),
        ("baseline", "baseline"),
        ("episodes", "n_pairs"),
        ("successes (method / baseline)", lambda r: f"{r['successes']} / {r['baseline_successes']}"),
        ("only method", "only_variant"),
        ("only baseline", "only_baseline"),
        ("p", lambda r: f"{r['p_value']:.2f}" if r["p_value"] >= 0.01 else "< 0.01"),
    ]
    return head + markdown_table(rows, columns)
