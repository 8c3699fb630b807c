"""Merging per-seed ablation outputs gives what one call over all seeds gives, and refuses inputs from different
studies, a fit rated twice, unknown files and an existing output."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.ablations import gains, merge, seed_failure


def _gains_result(seeds: list[int], run: str = "run", gain_list: tuple[float, ...] = (0.1, 10.0)) -> dict:
    """A gain study as :func:`gains.study` writes it: per seed, its rated rows and then its harness row."""
    rows = []
    for seed in seeds:
        for loop in ("error", "kinematic"):
            for gain in gain_list:
                value = 0.1 * seed + gain / 100 + (loop == "kinematic") / 10
                rows.append(dict(seed=seed, env="Hopper-v4", loop=loop, gain=gain, mean_return=value, normalized=value))
        rows.append(dict(seed=seed, env="Hopper-v4", harness={"rmbil": 0.5 + seed / 10}))
    return dict(run=run, env="Hopper-v4", demos=1, episodes=5, gains=list(gain_list), loops=["error", "kinematic"], rows=rows)


def _members_result(seeds: list[int], run: str = "run", method: str = "rmbil") -> dict:
    cells = {f"n1_s{s}": dict(members={str(s): 0.5, str(s + 7): 0.6}, ensemble=0.55 + s / 100) for s in seeds}
    return dict(env_id="Hopper-v4", n_demos=1, run=run, method=method, cells=cells)


@pytest.mark.parametrize("make", [_gains_result, _members_result])
def test_merging_per_seed_outputs_equals_one_call_over_all_seeds(make) -> None:
    whole = make([0, 2, 10], run="repo/run")
    parts = [make([10], run="scratch/a"), make([0], run="scratch/b"), make([2], run="scratch/c")]
    merged = merge.merge(parts, "repo/run")
    assert merged == whole
    render = gains.to_markdown if make is _gains_result else seed_failure.members_to_markdown
    assert merge.to_markdown(merged) == render(whole)


def test_inputs_from_different_studies_are_refused() -> None:
    with pytest.raises(ValueError, match="gains differs"):
        merge.merge([_gains_result([0]), _gains_result([1], gain_list=(0.1, 1.0))], "run")
    with pytest.raises(ValueError, match="method differs"):
        merge.merge([_members_result([0]), _members_result([1], method="mbil")], "run")
    with pytest.raises(ValueError, match="different kinds"):
        merge.merge([_gains_result([0]), _members_result([1])], "run")
    with pytest.raises(ValueError, match="only those two can be merged"):
        merge.merge([dict(env_id="Hopper-v4", fits={})], "run")
    with pytest.raises(ValueError, match="only those two can be merged"):
        merge.merge([[1, 2]], "run")
    with pytest.raises(ValueError, match="only those two can be merged"):
        merge.merge([5], "run")


@pytest.mark.parametrize("make", [_gains_result, _members_result])
def test_a_fit_rated_by_two_inputs_is_refused(make) -> None:
    with pytest.raises(ValueError, match="again"):
        merge.merge([make([0, 1]), make([1])], "run", ["a.json", "b.json"])


def _write(folder: Path, name: str, result: dict) -> Path:
    folder.mkdir(parents=True)
    path = folder / name
    path.write_text(json.dumps(result))
    return path


def test_cli_writes_the_merged_files_and_never_overwrites(tmp_path: Path, capsys) -> None:
    name = "gains_Hopper-v4_n1.json"
    inputs = [str(_write(tmp_path / f"s{s}", name, _gains_result([s]))) for s in (1, 0)]
    out = tmp_path / "repo"
    merge.main([*inputs, "--out", str(out), "--run", "repo/run"])
    written = json.loads((out / name).read_text())
    assert written == _gains_result([0, 1], run="repo/run")
    assert (out / name).with_suffix(".md").read_text() == gains.to_markdown(written)
    capsys.readouterr()
    with pytest.raises(SystemExit, match="exists"):
        merge.main([*inputs, "--out", str(out)])
    assert json.loads((out / name).read_text()) == written


def test_cli_refuses_mixed_file_names_and_missing_inputs(tmp_path: Path, capsys) -> None:
    a = _write(tmp_path / "a", "gains_Hopper-v4_n1.json", _gains_result([0]))
    b = _write(tmp_path / "b", "gains_Hopper-v4_n5.json", _gains_result([1]))
    with pytest.raises(SystemExit):
        merge.main([str(a), str(b), "--out", str(tmp_path / "out")])
    assert "different file names" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        merge.main([str(a), str(tmp_path / "c" / a.name), "--out", str(tmp_path / "out")])
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
