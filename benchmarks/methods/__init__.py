"""The methods of the benchmark harness behind one interface: RMBIL, MBIL, BC, DART and GAIL.

Every method is a :class:`~benchmarks.methods.base.Learner`: ``fit(demos, env_id, seed)`` trains it and returns an
info dict (wall-clock, environment steps, expert queries and method-specific details), ``policy`` is an SB3
``BasePolicy``, ``variants()`` lists the policies to evaluate (RMBIL at several ``K_n``, GAIL at several
checkpoints), and ``save`` / ``load`` store and restore what evaluation needs. One module per method; :data:`METHODS`
is the registry by name and :func:`make_learner` builds one.

Network size, as the paper's appendix C.2 asks of every baseline: the imitating policy has 4 hidden layers of 320 ELU
units (:data:`~benchmarks.methods.policies.POLICY_HIDDEN`), with observations normalized.

Example:
    >>> from sb3_rmbil import demos
    >>> learner = make_learner("bc", n_batches=500)
    >>> info = learner.fit(demos.load("Hopper-v4", 5), "Hopper-v4", seed=0)
    >>> action, _ = learner.policy.predict(obs, deterministic=True)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from benchmarks.methods.base import Learner
from benchmarks.methods.bc import BCLearner
from benchmarks.methods.dart import DARTLearner
from benchmarks.methods.evaluation import (
    env_spaces,
    evaluate_episodes,
    evaluate_returns,
    predict_latency_us,
    random_policy,
)
from benchmarks.methods.gail import GAILLearner
from benchmarks.methods.rmbil import MBILLearner, RMBILLearner
from sb3_rmbil.registry import Registry

__all__ = [
    "METHODS",
    "Learner",
    "env_spaces",
    "evaluate_episodes",
    "evaluate_returns",
    "get_method",
    "make_learner",
    "parse_methods",
    "predict_latency_us",
    "random_policy",
    "BCLearner",
    "DARTLearner",
    "GAILLearner",
    "MBILLearner",
    "RMBILLearner",
]

#: Every method of the harness, by name.
METHODS: Registry[type[Learner]] = Registry(
    "method",
    {"rmbil": RMBILLearner, "mbil": MBILLearner, "bc": BCLearner, "dart": DARTLearner, "gail": GAILLearner},
)


def get_method(name: str) -> type[Learner]:
    """The learner class registered as ``name``.

    Raises:
        ValueError: For an unknown name, listing the valid ones.
    """
    return METHODS.get(name)


def make_learner(name: str, **settings: Any) -> Learner:
    """A learner of method ``name`` with ``settings`` overriding its defaults.

    Raises:
        ValueError: For an unknown method.
        TypeError: For an unknown setting.
    """
    return get_method(name)(**settings)


def parse_methods(spec: str | Sequence[str]) -> list[str]:
    """Method names from ``"rmbil,bc"`` (or a list), validated, duplicates dropped, order kept.

    Raises:
        ValueError: For an unknown name or an empty list.
    """
    names = [n.strip() for n in (spec.split(",") if isinstance(spec, str) else spec) if n.strip()]
    if not names:
        raise ValueError(f"No method given; valid names are {sorted(METHODS)}.")
    return list(dict.fromkeys(METHODS.check_all(names)))
