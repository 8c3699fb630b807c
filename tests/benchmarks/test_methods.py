"""GAIL's budget, checkpoints, best-checkpoint choice and save/load; RMBIL's variants and the env's position dims."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks import methods as M
from benchmarks.harness import cells
from benchmarks.harness.presets import HARNESS_PRESETS


@pytest.fixture(scope="module")
def gail_fit() -> M.Learner:

    gail = M.make_learner("gail", **{**HARNESS_PRESETS["quick"].methods["gail"], "total_timesteps": 192})
    gail.fit(cells.load_demos("Hopper-v4", [0], "stochastic", 50), "Hopper-v4", seed=0, progress_bar=False)
    return gail


def test_gail_trains_its_budget_with_a_checkpoint_every_interval(gail_fit) -> None:
    info = gail_fit.info
    assert info["env_steps"] == 192 and info["gail_rounds"] == 3 and info["round_steps"] == 64
    assert [c["label"] for c in info["checkpoints"]] == ["64", "128", "192"]
    assert [c["steps"] for c in info["checkpoints"]] == [64, 128, 192]
    best = max(info["checkpoints"], key=lambda c: c["eval_mean"])
    assert info["best_checkpoint"] == best["label"]
    names = [name for name, _ in gail_fit.variants("demos")]
    assert names == ["gail", "gail[192]"]
    assert [name for name, _ in gail_fit.variants("robustness")] == ["gail", "gail[64]", "gail[128]", "gail[192]"]


def test_gail_best_checkpoint_is_the_policy(gail_fit) -> None:
    obs = np.linspace(-1, 1, 11, dtype=np.float32)
    best = dict(gail_fit.variants("robustness"))[f"gail[{gail_fit.info['best_checkpoint']}]"]
    np.testing.assert_array_equal(
        gail_fit.policy.predict(obs, deterministic=True)[0], best.predict(obs, deterministic=True)[0]
    )


def test_gail_save_load_round_trips(gail_fit, tmp_path: Path) -> None:
    gail_fit.save(tmp_path)
    loaded = M.GAILLearner.load(tmp_path, "Hopper-v4", gail_fit.settings)
    obs = np.linspace(-1, 1, 11, dtype=np.float32)
    mine, theirs = dict(gail_fit.variants("robustness")), dict(loaded.variants("robustness"))
    assert list(mine) == list(theirs)
    for name, policy in mine.items():
        np.testing.assert_array_equal(
            policy.predict(obs, deterministic=True)[0], theirs[name].predict(obs, deterministic=True)[0]
        )


def test_rmbil_variants_cover_every_gain_and_outer_loop_and_restore_the_policy(affine_mbil) -> None:
    import copy

    learner = M.make_learner("rmbil", eval_gains=[0.1, 1.0], eval_outer_loops=["error", "trajectory"])
    learner.model = copy.deepcopy(affine_mbil)
    seen = [(name, round(policy.gain, 6), policy.outer_loop) for name, policy in learner.variants("demos")]
    assert seen == [
        ("rmbil[K=0.1]", 0.1, "error"),
        ("rmbil[K=1]", 1.0, "error"),
        ("rmbil[K=0.1,trajectory]", 0.1, "trajectory"),
        ("rmbil[K=1,trajectory]", 1.0, "trajectory"),
    ]
    assert (learner.model.policy.gain, learner.model.policy.outer_loop) == (affine_mbil.policy.gain, "error")
    one = M.make_learner("rmbil", eval_gains=[1.0], eval_outer_loops=["trajectory"])
    one.model = learner.model
    assert [name for name, _ in one.variants("demos")] == ["rmbil[trajectory]"]
    # The setting is in the fingerprint only when it differs from the loop of the folders written before it.
    assert "eval_outer_loops" not in M.make_learner("rmbil").fingerprint()
    assert learner.fingerprint()["eval_outer_loops"] == ["error", "trajectory"]
    bad = M.make_learner("rmbil", eval_outer_loops=["feedforward"])
    bad.model = learner.model
    with pytest.raises(ValueError, match="Unknown outer loop 'feedforward'"):
        list(bad.variants("demos"))


def test_rmbil_learner_gives_the_policy_the_envs_position_dims(affine_mbil) -> None:
    """The ``"kinematic"`` loop's dims come from ``sb3_rmbil.envs.position_dims`` for a listed env; elsewhere the
    variant fails with the policy's own message."""
    import copy

    learner = M.make_learner("rmbil", eval_gains=[1.0], eval_outer_loops=["kinematic"])
    learner.model = copy.deepcopy(affine_mbil)
    learner._use_policy("an unlisted env")
    assert learner.policy.position_dims is None
    with pytest.raises(ValueError, match="set policy.position_dims first"):
        list(learner.variants("demos"))
    learner._use_policy("MountainCarContinuous-v0")  # one position dim, as the toy's first
    assert learner.policy.position_dims == (0,)
    assert [(name, policy.outer_loop) for name, policy in learner.variants("demos")] == [("rmbil[kinematic]", "kinematic")]
    learner.policy.position_dims = None
    with pytest.raises(ValueError, match="distinct indices in"):  # a terrain has its base env's: Hopper's 5
        learner._use_policy("sb3_rmbil/HopperUneven-v0")
