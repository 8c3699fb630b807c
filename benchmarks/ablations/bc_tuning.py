"""The tuning sweep behind the harness's BC defaults (issue #13), on tuning seeds kept apart from every evaluation.

Each cell is (env, loss, l2_weight, number of demonstrations, tuning seed): one BC fit of ``--epochs`` passes whose
epoch is chosen by held-out action MSE (``benchmarks.methods.bc.train_bc``), then ``--episodes`` episodes on the
tuning stream (:data:`benchmarks.seeds.TUNE_EVAL_SEED`; tuning seeds start at
:data:`benchmarks.seeds.TUNING_SEEDS_FROM`, which no harness run trains with). A cell records both numbers, so the
table can say which criterion picks which setting, and how many environment returns the tuning saw.

Run ``python -m benchmarks.ablations.bc_tuning --env Hopper-v4 --demos 50 --seeds 1``; finished cells are skipped.

With ``--members M`` it instead measures ensembles of the default BC (``n_members``): each tuning seed trains ``M``
single policies with the seeds an ensemble's members get (``benchmarks.seeds.MEMBER_SEED_STRIDE``), evaluates each
alone, and then the ensembles of its first ``K`` members for every ``K`` in ``--ensembles``, all on the tuning stream.
Members are saved (``members/``), so larger ensembles reuse them.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.harness.cells import demo_indices, load_demos, n_shipped
from benchmarks.harness.storage import env_tag, write_json_once
from benchmarks.methods.bc import BC_DEFAULTS, train_bc
from benchmarks.methods.evaluation import env_spaces, evaluate_returns
from benchmarks.methods.policies import EnsemblePolicy, load_policy_state, make_policy, save_policy_state
from benchmarks.seeds import MEMBER_SEED_STRIDE, TUNE_EVAL_SEED, TUNING_SEEDS_FROM, eval_seed
from sb3_rmbil import demos

LOSSES = ("mse", "nll")
L2_WEIGHTS = (0.0, 1e-4, 1e-3, 1e-2)


def _fit_and_evaluate(
    env_id: str, n_demos: int, seed: int, fit_seed: int, settings: dict, episodes: int, save_to: Path | None = None
) -> dict:
    """One BC policy (``settings``, one member) on tuning seed ``seed``'s demonstrations, trained with ``fit_seed``
    and evaluated on that seed's tuning stream; saved to ``save_to`` when given. Returns the common record fields."""
    obs_space, act_space, _ = env_spaces(env_id)
    indices = demo_indices(n_demos, seed, n_shipped(env_id))
    start = time.perf_counter()
    fit = train_bc(load_demos(env_id, indices), obs_space, act_space, fit_seed, settings, progress_bar=False)
    seconds = time.perf_counter() - start
    if save_to is not None:
        save_to.parent.mkdir(parents=True, exist_ok=True)
        save_policy_state(fit.policy, save_to)
    returns, lengths = evaluate_returns(fit.policy, env_id, episodes, eval_seed(TUNE_EVAL_SEED, seed))
    return dict(
        env_id=env_id,
        n_demos=n_demos,
        seed=seed,
        settings=settings,
        demo_indices=indices,
        fit_seconds=seconds,
        selected_epoch=fit.selected_epoch,
        validation_mse=fit.validation_mse,
        validation_curve=fit.validation_curve,
        returns=returns,
        lengths=lengths,
        normalized=float(np.mean(demos.normalize_return(env_id, np.array(returns)))),
    )


def run_cell(env_id: str, loss: str, l2: float, n_demos: int, seed: int, epochs: int, episodes: int) -> dict:
    """Fits and evaluates one tuning cell; returns its record."""
    settings = dict(BC_DEFAULTS, loss=loss, l2_weight=l2, n_epochs=epochs, n_members=1)
    return dict(loss=loss, l2_weight=l2, **_fit_and_evaluate(env_id, n_demos, seed, seed, settings, episodes))


def run_member(env_id: str, n_demos: int, seed: int, member: int, epochs: int, episodes: int, path: Path) -> dict:
    """Fits member ``member`` of tuning seed ``seed``'s ensemble alone (default BC), saves it next to ``path``, and
    evaluates it; returns its record."""
    settings = dict(BC_DEFAULTS, n_epochs=epochs, n_members=1)
    fit_seed = seed + member * MEMBER_SEED_STRIDE
    record = _fit_and_evaluate(env_id, n_demos, seed, fit_seed, settings, episodes, path.with_suffix(".pt"))
    return dict(member=member, **record)


def run_ensemble(env_id: str, member_paths: list[Path], episodes: int, seed: int) -> dict:
    """Evaluates the mean-action ensemble of the saved members ``member_paths`` on tuning seed ``seed``'s stream."""
    obs_space, act_space, _ = env_spaces(env_id)
    policy = EnsemblePolicy(
        [load_policy_state(make_policy(obs_space, act_space, "demo"), p.with_suffix(".pt")) for p in member_paths]
    )
    policy.set_training_mode(False)
    returns, lengths = evaluate_returns(policy, env_id, episodes, eval_seed(TUNE_EVAL_SEED, seed))
    return dict(
        n_members=len(member_paths),
        seed=seed,
        returns=returns,
        lengths=lengths,
        normalized=float(np.mean(demos.normalize_return(env_id, np.array(returns)))),
    )


def members_table(members: list[dict], ensembles: list[dict]) -> str:
    """Markdown: per (env, demos, passes, tuning seed), each member alone and each ensemble size."""
    lines = [
        "| env | demos | passes | tuning seed | members alone | "
        + " | ".join(f"ensemble of {k}" for k in sorted({e["n_members"] for e in ensembles}))
        + " |"
    ]
    sizes = sorted({e["n_members"] for e in ensembles})
    lines.append("|---|---|---|---|---|" + "---|" * len(sizes))
    key = lambda c: (c["env_id"], c["n_demos"], c["settings"]["n_epochs"], c["seed"])  # noqa: E731
    for k, group in itertools.groupby(sorted(members, key=key), key=key):
        alone = " / ".join(f"{c['normalized']:.2f}" for c in sorted(group, key=lambda c: c["member"]))
        by_size = {
            e["n_members"]: e["normalized"] for e in ensembles if (e["env_id"], e["n_demos"], e["epochs"], e["seed"]) == k
        }
        lines.append(
            f"| {k[0]} | {k[1]} | {k[2]} | {k[3]} | {alone} | "
            + " | ".join(f"{by_size[n]:.3f}" if n in by_size else "" for n in sizes)
            + " |"
        )
    return "\n".join(lines) + "\n"


def table(cells: list[dict]) -> str:
    """Markdown: per setting, held-out action MSE (the selection criterion) and the tuning return."""
    lines = [
        "| env | demos | loss | l2_weight | seeds | held-out action MSE | selected epoch | tuning normalized return |",
        "|---|---|---|---|---|---|---|---|",
    ]
    key = lambda c: (c["env_id"], c["n_demos"], c["loss"], c["l2_weight"])  # noqa: E731
    for k, group in itertools.groupby(sorted(cells, key=key), key=key):
        group = list(group)
        lines.append(
            f"| {k[0]} | {k[1]} | {k[2]} | {k[3]:g} | {len(group)} | {np.mean([c['validation_mse'] for c in group]):.4f} "
            f"| {'/'.join(str(c['selected_epoch']) for c in group)} | {np.mean([c['normalized'] for c in group]):.3f} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Hopper-v4")
    parser.add_argument("--demos", default="50")
    parser.add_argument("--seeds", type=int, default=1, help=f"tuning seeds {TUNING_SEEDS_FROM}..")
    parser.add_argument("--losses", default=",".join(LOSSES))
    parser.add_argument("--l2", default=",".join(f"{w:g}" for w in L2_WEIGHTS))
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--run", type=Path, default=Path("benchmarks/results/bc_tuning"))
    parser.add_argument("--members", type=int, default=0, help="measure ensembles of this many default-BC members")
    parser.add_argument("--ensembles", default="3,5", help="ensemble sizes evaluated with --members")
    parser.add_argument("--table", action="store_true", help="only print the table of the finished cells")
    args = parser.parse_args()
    if args.members:
        run_members_sweep(args)
        return
    cells_dir = args.run / "cells"
    if not args.table:
        torch.set_num_threads(1)
        for n in [int(v) for v in args.demos.split(",")]:
            for seed in range(TUNING_SEEDS_FROM, TUNING_SEEDS_FROM + args.seeds):
                for loss in args.losses.split(","):
                    for l2 in [float(v) for v in args.l2.split(",")]:
                        path = cells_dir / env_tag(args.env) / f"{loss}_l2{l2:g}_n{n}_s{seed}_e{args.epochs}.json"
                        if path.exists():
                            continue
                        record = run_cell(args.env, loss, l2, n, seed, args.epochs, args.episodes)
                        write_json_once(path, record)
                        print(
                            f"{path.name}: val MSE {record['validation_mse']:.4f}, normalized {record['normalized']:.3f}",
                            flush=True,
                        )
    cells = [json.loads(p.read_text()) for p in sorted(cells_dir.glob("**/*.json"))]
    print(table(cells), end="")


def run_members_sweep(args: argparse.Namespace) -> None:
    """The ``--members`` mode of :func:`main`."""
    members_dir, ensembles_dir = args.run / "members" / env_tag(args.env), args.run / "ensembles" / env_tag(args.env)
    sizes = [int(v) for v in args.ensembles.split(",")]
    if max(sizes) > args.members:
        raise SystemExit(f"--ensembles {args.ensembles} needs at least {max(sizes)} --members")
    if not args.table:
        torch.set_num_threads(1)
        for n in [int(v) for v in args.demos.split(",")]:
            for seed in range(TUNING_SEEDS_FROM, TUNING_SEEDS_FROM + args.seeds):
                paths = [members_dir / f"n{n}_s{seed}_e{args.epochs}_m{m}.json" for m in range(args.members)]
                for m, path in enumerate(paths):
                    if not path.exists():
                        write_json_once(path, run_member(args.env, n, seed, m, args.epochs, args.episodes, path))
                        print(f"{path.name}: normalized {json.loads(path.read_text())['normalized']:.3f}", flush=True)
                for k in sizes:
                    path = ensembles_dir / f"n{n}_s{seed}_e{args.epochs}_k{k}.json"
                    if not path.exists():
                        record = dict(env_id=args.env, n_demos=n, epochs=args.epochs)
                        record.update(run_ensemble(args.env, paths[:k], args.episodes, seed))
                        write_json_once(path, record)
                        print(f"{path.name}: normalized {record['normalized']:.3f}", flush=True)
    load = lambda d: [json.loads(p.read_text()) for p in sorted(d.glob("*.json"))]  # noqa: E731
    print(members_table(load(members_dir), load(ensembles_dir)), end="")


if __name__ == "__main__":
    main()
