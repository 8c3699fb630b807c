"""The probe's table from its JSON files: mean returns per variant and seed, the share of terrain episodes without a
fall and the distance walked, and each variant minus the control, paired by episode (± its standard error). Run from
the repository root: ``python benchmarks/results/hopper_action_noise_probe/table.py``."""

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
TERRAINS = ["Hopper-v4", "sb3_rmbil/HopperUneven-v0", "sb3_rmbil/HopperSlope05-v0", "sb3_rmbil/HopperSlope10-v0"]
VARIANTS = ["default", "act0.3", "act1.0"]


def load(seed: int, variant: str) -> dict | None:
    path = HERE / f"s{seed}" / f"{variant}.json"
    return json.loads(path.read_text()) if path.exists() else None


def cell(rec: dict, terrain: str) -> str:
    out = rec["terrains"][terrain]
    text = f"{np.mean(out['returns']):.0f}"
    if terrain == "Hopper-v4":
        return text
    no_fall = 1 - np.mean(np.asarray(out["falls"]) > 0)
    return f"{text} ({no_fall:.0%}, {np.mean(out['distances']):.1f})"


print("| seed | variant | " + " | ".join(t.split("/")[-1] for t in TERRAINS) + " | phase 3 + CVAE (s) |")
print("|---" * (len(TERRAINS) + 3) + "|")
pooled = {v: {t: [] for t in TERRAINS} for v in VARIANTS[1:]}
for seed in (100, 101, 102):
    control = load(seed, "default")
    for variant in VARIANTS:
        rec = load(seed, variant)
        if rec is None:
            continue
        print(
            f"| {seed} | {variant} | " + " | ".join(cell(rec, t) for t in TERRAINS) + f" | {rec['phase_3_cvae_seconds']:.0f} |"
        )
        if variant == "default" or control is None:
            continue
        diffs = []
        for t in TERRAINS:
            d = np.asarray(rec["terrains"][t]["returns"]) - np.asarray(control["terrains"][t]["returns"])
            pooled[variant][t].append(d)
            diffs.append(f"{d.mean():+.0f} ± {d.std(ddof=1) / np.sqrt(len(d)):.0f}")
        print(f"| {seed} | {variant} - default | " + " | ".join(diffs) + " | |")
for variant, per_terrain in pooled.items():
    if not per_terrain[TERRAINS[0]]:
        continue
    diffs = []
    for t in TERRAINS:
        d = np.concatenate(per_terrain[t])
        diffs.append(f"**{d.mean():+.0f}** ± {d.std(ddof=1) / np.sqrt(len(d)):.0f}")
    print(f"| pooled | {variant} - default | " + " | ".join(diffs) + " | |")
