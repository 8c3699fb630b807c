"""The probe's tables from its JSON files (``n<demos>/s<seed>/<variant>.json``): mean returns per variant and seed,
the share of terrain episodes without a fall and the distance walked, and each variant minus the control, paired by
episode (± its standard error); then the one-demonstration cells of ``one_demo/`` (normalized, per draw). Run from
the repository root: ``PYTHONPATH=. python benchmarks/results/hopper_closed_loop/table.py``."""

import json
from pathlib import Path

import numpy as np

from sb3_rmbil import demos as D

HERE = Path(__file__).parent
TERRAINS = ["Hopper-v4", "sb3_rmbil/HopperUneven-v0", "sb3_rmbil/HopperSlope05-v0", "sb3_rmbil/HopperSlope10-v0"]
VARIANTS = ["default", "cl4", "cl4_s0.05"]
SEEDS = (100, 101, 102)


def load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def cell(rec: dict, terrain: str) -> str:
    out = rec["terrains"][terrain]
    text = f"{np.mean(out['returns']):.0f}"
    if terrain == "Hopper-v4":
        return text
    no_fall = 1 - np.mean(np.asarray(out["falls"]) > 0)
    return f"{text} ({no_fall:.0%}, {np.mean(out['distances']):.1f})"


def se(d: np.ndarray) -> float:
    return float(d.std(ddof=1) / np.sqrt(len(d)))


def terrain_tables() -> None:
    for demos in (5, 50):
        print(f"\n{demos} demonstrations\n")
        print("| seed | variant | " + " | ".join(t.split("/")[-1] for t in TERRAINS) + " | refinement (s) |")
        print("|---" * (len(TERRAINS) + 3) + "|")
        pooled = {v: {t: [] for t in TERRAINS} for v in VARIANTS[1:]}
        flat_means = {v: [] for v in VARIANTS}
        for seed in SEEDS:
            control = load(HERE / f"n{demos}" / f"s{seed}" / "default.json")
            for variant in VARIANTS:
                rec = load(HERE / f"n{demos}" / f"s{seed}" / f"{variant}.json")
                if rec is None:
                    continue
                flat_means[variant].append(np.mean(rec["terrains"][TERRAINS[0]]["returns"]))
                cells = " | ".join(cell(rec, t) for t in TERRAINS)
                seconds = f"{rec['refinement_seconds']:.0f}" if variant != "default" else "-"
                print(f"| {seed} | {variant} | {cells} | {seconds} |")
                if variant == "default" or control is None:
                    continue
                diffs = []
                for t in TERRAINS:
                    d = np.asarray(rec["terrains"][t]["returns"]) - np.asarray(control["terrains"][t]["returns"])
                    pooled[variant][t].append(d)
                    diffs.append(f"{d.mean():+.0f} ± {se(d):.0f}")
                print(f"| {seed} | {variant} - default | " + " | ".join(diffs) + " | |")
        for variant, per_terrain in pooled.items():
            if not per_terrain[TERRAINS[0]]:
                continue
            diffs = []
            for t in TERRAINS:
                d = np.concatenate(per_terrain[t])
                diffs.append(f"**{d.mean():+.0f}** ± {se(d):.0f}")
            print(f"| pooled | {variant} - default | " + " | ".join(diffs) + " | |")
        print()
        for variant in VARIANTS[1:]:
            if flat_means[variant] and len(flat_means[variant]) == len(flat_means["default"]):
                ratio = np.mean(flat_means[variant]) / np.mean(flat_means["default"]) - 1
                worst = min(v / c - 1 for v, c in zip(flat_means[variant], flat_means["default"], strict=True))
                print(f"- {variant}: flat mean {ratio:+.1%} against the control's (worst seed {worst:+.1%})")


def one_demo_table() -> None:
    root = HERE / "one_demo" / "Hopper-v4"
    if not root.exists():
        return
    print("\n1 demonstration (normalized; draws 0 / 1 / 2)\n")
    print("| variant | " + " | ".join(f"s{s}" for s in SEEDS) + " | mean | worst | cells at least 0.8 | seconds |")
    print("|---" * (len(SEEDS) + 5) + "|")
    for variant in ("default", "cl4"):
        per_seed, values, seconds = [], [], []
        for seed in SEEDS:
            row = []
            for draw in range(3):
                rec = load(root / (variant + (f"_d{draw}" if draw else "")) / f"n1_s{seed}.json")
                if rec is None:
                    row.append("-")
                    continue
                score = float(np.mean(D.normalize_return("Hopper-v4", np.asarray(rec["returns"]))))
                values.append(score)
                row.append(f"{score:.3f}")
                seconds.append(rec["generator"]["seconds"] + rec.get("generator_closed_loop", {}).get("seconds", 0))
            per_seed.append(" / ".join(row))
        if not values:
            continue
        v = np.asarray(values)
        span = f"{min(seconds):.0f}-{max(seconds):.0f}"
        print(
            f"| {variant} | " + " | ".join(per_seed) + f" | {v.mean():.3f} | {v.min():.3f} | {(v >= 0.8).sum()} / {len(v)}"
            f" | {span} |"
        )


terrain_tables()
one_demo_table()
