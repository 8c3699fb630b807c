"""Every seed stream of the project, in one place, so that no evaluation episode starts where another stream did.

Seeds of Gymnasium resets (``env.reset(seed=s)``, or a ``VecEnv`` seeded with ``s`` whose sub-env ``i`` gets ``s + i``
and whose later episodes continue that generator):

* shipped demonstrations: ``0, 1, ...`` (below 1000; 50 kept per env and kind, the rejected ones recorded),
  ``benchmarks/experts/make_demos.py``;
* reference returns: reset seed ``10_000``, random policy's action seed ``20_000`` (``make_demos.py``'s ``EVAL_SEED``
  and ``RANDOM_SEED``);
* expert training's own evaluation env: ``seed + 10_000`` (``benchmarks/experts/train.py``; not an imitator's);
* demos sweep evaluation: ``DEMOS_EVAL_SEED + 1000 * training seed`` (:mod:`benchmarks.experiments.demos`, ablations);
* robustness evaluation: ``ROBUST_EVAL_SEED + 1000 * training seed`` (:mod:`benchmarks.experiments.robustness`,
  ablations);
* GAIL checkpoint selection: ``GAIL_CHECKPOINT_EVAL_SEED + 1000 * training seed`` (:mod:`benchmarks.methods.gail`);
* tuning evaluation (BC tuning sweep, ``benchmarks/ablations/bc_tuning.py``): ``TUNE_EVAL_SEED + 1000 * tuning seed``,
  with tuning seeds of 100 and above, which no harness run trains with;
* DART's noisy expert rollouts: 31-bit seeds drawn from the fit's ``np.random.default_rng(training seed)``;
* the main job (``python -m sb3_rmbil``): LQR demonstrations from ``seed``, evaluation from ``seed + 1000``.

Training seeds are ``0, 1, 2, ...`` (``--seeds N``), so each evaluation stream below holds 1000 episodes per training
seed before it meets the next seed's, and the streams are a million apart. :func:`check_disjoint` tests it.
"""

from __future__ import annotations

#: Base of the demos sweep's evaluation stream.
DEMOS_EVAL_SEED = 1_000_000
#: Base of the robustness experiment's evaluation stream.
ROBUST_EVAL_SEED = 2_000_000
#: Base of the stream GAIL uses to choose its best checkpoint (kept apart from the final evaluation).
GAIL_CHECKPOINT_EVAL_SEED = 3_000_000
#: Base of the stream the tuning sweeps evaluate on (tuning seeds, never the harness's evaluation stream).
TUNE_EVAL_SEED = 4_000_000
#: Training seeds of tuning sweeps start here; harness runs use 0, 1, 2, ...
TUNING_SEEDS_FROM = 100
#: Reset seed of the shipped reference returns, and the action seed of their random policy.
REFERENCE_EVAL_SEED = 10_000
REFERENCE_RANDOM_SEED = 20_000
#: Demonstration reset seeds lie below this.
DEMO_SEEDS_BELOW = 1_000
#: Episodes one training seed may take from an evaluation stream.
EPISODES_PER_SEED = 1_000
#: Seed offset between ensemble members (BC's policies, RMBIL's fits): member ``m`` of a fit with training seed ``s``
#: trains with ``s + m * MEMBER_SEED_STRIDE``, so member 0 is the one-model fit of the same seed.
MEMBER_SEED_STRIDE = 104_729


def eval_seed(base: int, training_seed: int) -> int:
    """First reset seed of the evaluation stream ``base`` for ``training_seed``."""
    return base + EPISODES_PER_SEED * int(training_seed)


def check_disjoint(training_seeds: int = 100, episodes: int = 100) -> None:
    """Raises ``AssertionError`` if two streams share a reset seed for these training seeds and episodes."""
    used: dict[int, str] = {s: "demonstrations" for s in range(DEMO_SEEDS_BELOW)}
    for s in range(REFERENCE_EVAL_SEED, REFERENCE_EVAL_SEED + episodes):
        used[s] = "reference returns"
    streams = (
        ("demos", DEMOS_EVAL_SEED),
        ("robustness", ROBUST_EVAL_SEED),
        ("gail", GAIL_CHECKPOINT_EVAL_SEED),
        ("tuning", TUNE_EVAL_SEED),
    )
    for name, base in streams:
        for t in range(training_seeds):
            for s in range(eval_seed(base, t), eval_seed(base, t) + episodes):
                if s in used:
                    raise AssertionError(f"reset seed {s} is in both the {used[s]} and the {name} stream")
                used[s] = name
