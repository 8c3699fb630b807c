"""Merges the per-seed outputs of one ablation into one file, as if one call had rated every seed.

A sweep whose cells ran in separate run folders (one per seed, to train them side by side) leaves one
``gains_<env>_n<demos>.json`` (:mod:`benchmarks.ablations.gains`) or ``ensemble_members_<env>_n<demos>.json``
(:mod:`benchmarks.ablations.seed_failure` ``--members``) per folder. This joins their rows, checks that they come
from the same study (env, demonstrations, episodes, gains and loops, or method) and that no seed is rated twice,
and renders the table with the study's own Markdown function, so the merged ``.md`` reads exactly as one call's.
The merged result's ``run`` is ``--run``: the folder that holds (or will hold) all the fits.

Writes ``<name>.json`` and ``.md`` into ``--out``, under the inputs' common file name, and refuses to overwrite.

    python -m benchmarks.ablations.merge --out benchmarks/results/walker2d_default_x3 \\
        --run benchmarks/results/walker2d_default_x3 s0/gains_Walker2d-v4_n1.json s1/gains_Walker2d-v4_n1.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from benchmarks.ablations import gains, refuse_existing, seed_failure, write_result

# The fields that must agree across the inputs of each kind.
_GAINS_HEADER = ("env", "demos", "episodes", "gains", "loops")
_MEMBERS_HEADER = ("env_id", "n_demos", "method")


def kind_of(result: Any) -> str:
    """``"gains"`` or ``"members"``: which study wrote ``result``.

    Raises:
        ValueError: If it is neither a gain study nor an ensemble-members result.
    """
    if isinstance(result, dict):
        if all(k in result for k in ("gains", "loops", "rows")):
            return "gains"
        cells = result.get("cells")
        if "method" in result and isinstance(cells, dict):
            if all(isinstance(c, dict) and isinstance(c.get("members"), dict) for c in cells.values()):
                return "members"
    raise ValueError(
        "not a gain study (benchmarks.ablations.gains) nor an ensemble-members result "
        "(benchmarks.ablations.seed_failure --members); only those two can be merged"
    )


def _row_key(row: dict[str, Any]) -> tuple:
    """A gain-study row's identity: its fit, env and, for a rated row, loop and gain (else it is the harness row)."""
    if "loop" in row:
        return row["seed"], row["env"], row["loop"], float(row["gain"])
    return row["seed"], row["env"], "harness"


def _check_header(results: list[dict[str, Any]], names: list[str], fields: tuple[str, ...]) -> None:
    """Raises ``ValueError`` naming the first of ``fields`` on which the inputs differ."""
    for field in fields:
        values = [r.get(field) for r in results]
        if any(v != values[0] for v in values):
            listed = ", ".join(f"{n}: {v!r}" for n, v in zip(names, values, strict=True))
            raise ValueError(f"the inputs come from different studies: {field} differs ({listed})")


def _join(names: list[str], parts: list[list[tuple[Any, Any]]], what: str) -> dict[Any, Any]:
    """The ``(key, item)`` pairs of every input in one dict, refusing a key that two inputs (or one, twice) hold."""
    joined: dict[Any, Any] = {}
    for name, pairs in zip(names, parts, strict=True):
        for key, item in pairs:
            if key in joined:
                raise ValueError(f"{name} rates {what} {key} again: each must come from one input")
            joined[key] = item
    return joined


def merge(results: list[dict[str, Any]], run: str, names: list[str] | None = None) -> dict[str, Any]:
    """One result holding the rows (or cells) of every input, in training-seed order, with ``run`` as its run.

    Args:
        results: The loaded jsons, all of one kind (:func:`kind_of`).
        run: The merged result's ``run`` field.
        names: A label per input for error messages (default: its position).

    Raises:
        ValueError: If the inputs are of different kinds or studies, or two rate the same fit.
    """
    if not results:
        raise ValueError("nothing to merge: pass at least one input")
    names = names or [f"input {i}" for i in range(len(results))]
    kinds = [kind_of(r) for r in results]
    if len(set(kinds)) > 1:
        raise ValueError(f"the inputs are of different kinds: {dict(zip(names, kinds, strict=True))}")
    merged = dict(results[0], run=run)
    if kinds[0] == "gains":
        _check_header(results, names, _GAINS_HEADER)
        rows = _join(names, [[(_row_key(row), row) for row in r["rows"]] for r in results], "row")
        merged["rows"] = sorted(rows.values(), key=lambda r: r["seed"])  # stable: each seed's rows keep their order
    else:
        _check_header(results, names, _MEMBERS_HEADER)
        cells = _join(names, [list(r["cells"].items()) for r in results], "cell")
        merged["cells"] = {c: cells[c] for c in sorted(cells, key=lambda c: int(c.rsplit("_s", 1)[1]))}
    return merged


def to_markdown(result: dict[str, Any]) -> str:
    """The merged result's table, rendered by its own study."""
    if kind_of(result) == "gains":
        return gains.to_markdown(result)
    return seed_failure.members_to_markdown(result)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.ablations.merge", description=__doc__.split("\n\n")[0])
    p.add_argument("inputs", type=Path, nargs="+", help="the per-folder jsons, all with the same file name")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--run", default=None, help="the merged result's run field (default: --out)")
    args = p.parse_args(argv)
    file_names = sorted({path.name for path in args.inputs})
    if len(file_names) > 1:
        p.error(f"the inputs have different file names ({', '.join(file_names)}): merge one study at a time")
    missing = [str(path) for path in args.inputs if not path.is_file()]
    if missing:
        p.error(f"no such file: {', '.join(missing)}")
    stem = args.out / Path(file_names[0]).stem
    refuse_existing(stem)
    try:
        results = [json.loads(path.read_text()) for path in args.inputs]
        merged = merge(results, args.run or str(args.out), [str(path) for path in args.inputs])
    except (ValueError, json.JSONDecodeError) as err:
        raise SystemExit(f"cannot merge: {err}") from err
    write_result(stem, merged, to_markdown(merged))


if __name__ == "__main__":
    main()
