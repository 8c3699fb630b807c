"""benchmarks.combine: one demos summary from the cells of several runs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from benchmarks import combine
from benchmarks.experiments.robustness import terrains_for
from benchmarks.harness.storage import env_tag

ENV = "PointMaze_UMaze-v3"
FIT = dict(fit_seconds=10.0, env_steps=0, expert_queries=0, predict_us=100.0, n_transitions=6000)


def _cell(run: Path, method: str, n: int, seed: int, successes: list[bool], variants: tuple[str, ...] = ()) -> None:
    path = run / "demos" / "cells" / ENV / method / f"n{n}_s{seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    res = dict(returns=[100.0 * s for s in successes], lengths=[300] * len(successes), successes=successes)
    cell = dict(
        experiment="demos",
        env_id=ENV,
        method=method,
        n_demos=n,
        seed=seed,
        eval_seed=1000 * seed,
        termination="honoured",
        eval_seconds=1.0,
        fit=FIT,
        variants={v: res for v in (variants or (method,))},
    )
    path.write_text(json.dumps(cell))


def test_combine_labels_each_source_and_writes_one_table(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    _cell(a, "rmbil", 5, 0, [True, True, False, True])
    _cell(a, "rmbil", 20, 0, [True] * 4)
    _cell(b, "rmbil", 20, 0, [False] * 4, variants=("rmbil", "rmbil[K=1]"))
    _cell(b, "bc", 20, 0, [True, False, False, False])
    sources = [
        combine.Source(a, ENV, "rmbil", "rmbil[reachable]"),
        combine.Source(b, ENV, "rmbil", "rmbil"),
        combine.Source(b, ENV, "bc", "bc"),
    ]
    cells = combine.combined_cells(sources)
    assert sorted(v for c in cells for v in c["variants"]) == [
        "bc",
        "rmbil",
        "rmbil[K=1]",
        "rmbil[reachable]",
        "rmbil[reachable]",
    ]
    paths = combine.combine(sources, tmp_path / "out")
    table = paths["table"].read_text()
    rows = {tuple(c.strip() for c in line.split("|")[2:4]): line for line in table.splitlines() if ENV in line}
    assert "0.75 (0.75)" in rows[("rmbil[reachable]", "5")]
    assert "1.00 (1.00)" in rows[("rmbil[reachable]", "20")]
    assert "0.00 (0.00)" in rows[("rmbil", "20")]
    assert "0.25 (0.25)" in rows[("bc", "20")]
    assert paths["success_plot"].exists()
    paired = paths["paired"].read_text()  # at 20 only, where BC has a cell: episode by episode against BC
    assert f"| {ENV} | 20 | rmbil[reachable] | bc | 4 | 4 / 1 | 3 | 0 | 0.25 |" in paired
    assert f"| {ENV} | 20 | rmbil | bc | 4 | 0 / 1 | 0 | 1 | 1.00 |" in paired and "| 5 |" not in paired
    # the summary is never overwritten, and the source cells are untouched
    with pytest.raises(FileExistsError, match="not empty"):
        combine.combine(sources, tmp_path / "out")
    assert json.loads((a / "demos/cells" / ENV / "rmbil/n5_s0.json").read_text())["method"] == "rmbil"


def test_combine_refuses_a_missing_source_and_a_duplicate_label(tmp_path: Path) -> None:
    _cell(tmp_path / "a", "rmbil", 20, 0, [True])
    _cell(tmp_path / "b", "rmbil", 20, 0, [False])
    with pytest.raises(FileNotFoundError, match="check the run folder"):
        combine.combined_cells([combine.Source(tmp_path / "a", ENV, "bc", "bc")])
    same = [combine.Source(tmp_path / r, ENV, "rmbil", "rmbil") for r in ("a", "b")]
    with pytest.raises(ValueError, match="different labels"):
        combine.combined_cells(same)
    with pytest.raises(SystemExit, match="check the run folder"):
        combine.main(["--out", str(tmp_path / "out"), "--source", str(tmp_path / "a"), ENV, "dart", "dart"])


def _robust_cell(run: Path, terrain: str, method: str, seed: int | None, returns: list[float]) -> None:
    name = "ref.json" if seed is None else f"s{seed}.json"
    path = run / "robustness" / "cells" / env_tag(terrain) / method / name
    path.parent.mkdir(parents=True, exist_ok=True)
    res = dict(returns=returns, lengths=[1000] * len(returns), falls=[False] * len(returns), distances=[1.0] * len(returns))
    cell = dict(
        experiment="robustness",
        env_id="Hopper-v4",
        terrain=terrain,
        method=method,
        n_demos=None if seed is None else 50,
        seed=seed,
        eval_seed=0,
        termination="ignored",
        episode_steps=1000,
        eval_seconds=1.0,
        fit={} if seed is None else FIT,
        variants={method.lstrip("_"): res},
    )
    path.write_text(json.dumps(cell))


def test_combine_robustness_normalizes_every_source_with_one_runs_references(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for terrain in terrains_for("Hopper-v4"):
        for run, expert in ((a, 1000.0), (b, 2000.0)):
            _robust_cell(run, terrain, "_expert", None, [expert] * 2)
            _robust_cell(run, terrain, "_random", None, [0.0] * 2)
        _robust_cell(a, terrain, "rmbil", 0, [800.0, 800.0])
        _robust_cell(b, terrain, "bc", 0, [500.0, 500.0])
    sources = [combine.Source(a, "Hopper-v4", "rmbil", "rmbil"), combine.Source(b, "Hopper-v4", "bc", "bc")]
    paths = combine.combine(sources, tmp_path / "out", "robustness")  # references: the first source's run
    with open(paths["csv"], newline="") as f:
        rows = list(csv.DictReader(f))
    by_method = {(r["terrain"], r["method"]): float(r["normalized_terrain"]) for r in rows}
    assert len({t for t, _ in by_method}) == 4
    assert {v for (t, m), v in by_method.items() if m == "bc"} == {0.5}  # a's expert (1000), not b's (2000)
    assert {v for (t, m), v in by_method.items() if m == "rmbil"} == {0.8}
    assert paths["plot"].exists()
    with pytest.raises(FileExistsError, match="not empty"):
        combine.combine(sources, tmp_path / "out", "robustness")
    with pytest.raises(FileNotFoundError, match="pass --references"):
        combine.combine(sources, tmp_path / "out2", "robustness", references=tmp_path / "none")
    with pytest.raises(FileNotFoundError, match="No robustness cells"):
        combine.combined_cells([combine.Source(a, "Hopper-v4", "dart", "dart")], "robustness")
