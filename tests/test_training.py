"""The phase loop (sb3_rmbil.training) and what RMBIL's phases do with it: tolerance stops, learning-rate decay,
frozen dynamics in the controller phases, the action-consistency term, windows inside one trajectory."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch
from imitation.data import types
from imitation.util import logger as imit_logger

from sb3_rmbil import RMBIL, training
from sb3_rmbil.dataset import WindowDataset
from sb3_rmbil.normalization import Normalizer
from sb3_rmbil.presets import make_config
from sb3_rmbil.training import Phase, PhaseRunner
from tests import input_affine

TINY = dict(preset="tiny", horizon=4, dynamics_epochs=2, controller_epochs=2, robust_epochs=1, generator_epochs=1)


def _quadratic_phase(n_epochs: int, tol: float) -> tuple[Phase, torch.nn.Linear]:
    layer = torch.nn.Linear(1, 1, bias=False)
    return Phase("toy", layer, 0.1, n_epochs, tol, torch.arange(64), lambda idx: (layer.weight**2).sum()), layer


def _run(phase: Phase, **cfg) -> object:
    config = make_config("tiny", batch_size=64, **cfg)
    return PhaseRunner(torch.Generator().manual_seed(0)).run(phase, config, imit_logger.configure(format_strs=[]), False)


def test_tolerance_stops_a_phase_early() -> None:
    phase, _ = _quadratic_phase(n_epochs=500, tol=1e-3)
    result = _run(phase)
    assert result.status == "converged" and result.epochs < 500 and result.loss < 1e-3
    capped, _ = _quadratic_phase(n_epochs=3, tol=0.0)
    assert _run(capped).status == "max_epochs" and _run(_quadratic_phase(0, 0.0)[0]).status == "skipped"


def test_learning_rate_decays_every_n_epochs() -> None:
    phase, _ = _quadratic_phase(n_epochs=5, tol=0.0)
    result = _run(phase, lr_decay=0.5, lr_decay_every=2)
    # lr after the 5th epoch's record: decayed after epochs 2 and 4 -> 0.1 * 0.25.
    assert result.metrics["rmbil/toy_lr"] == pytest.approx(0.025)


def test_divergence_restores_the_last_good_weights() -> None:
    layer = torch.nn.Linear(1, 1, bias=False)
    calls = {"n": 0}

    def loss(idx: torch.Tensor) -> torch.Tensor:
        calls["n"] += 1
        return (layer.weight**2).sum() * (float("nan") if calls["n"] > 2 else 1.0)

    with pytest.warns(RuntimeWarning, match="restored"):
        result = _run(Phase("toy", layer, 0.1, 10, 0.0, torch.arange(64), loss))
    assert result.status == "diverged" and result.epochs == 2 and torch.isfinite(layer.weight).all()


class _InfiniteGradient(torch.autograd.Function):
    """The identity, with an infinite gradient: a finite loss whose gradient is not."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        return x.clone()

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        return grad * float("inf")


def test_non_finite_gradients_stop_the_phase() -> None:
    layer = torch.nn.Linear(1, 1, bias=False)
    calls = {"n": 0}

    def loss(idx: torch.Tensor) -> torch.Tensor:
        calls["n"] += 1
        square = (layer.weight**2).sum()
        return square if calls["n"] == 1 else _InfiniteGradient.apply(square)

    with pytest.warns(RuntimeWarning, match="gradients became non-finite in epoch 1"):
        result = _run(Phase("toy", layer, 0.1, 10, 0.0, torch.arange(64), loss), max_grad_norm=1.0)
    assert result.status == "diverged" and result.epochs == 1 and torch.isfinite(layer.weight).all()


def test_the_batch_loop_reads_nothing_back_per_batch(monkeypatch) -> None:
    """The loop reads its losses and finiteness flags once per epoch, not per batch: a GPU fit has no host sync per
    batch of its own (the optimizer's step counters live on the host)."""
    reads = {"n": 0}
    for name in ("item", "__bool__", "__float__"):
        original = getattr(torch.Tensor, name)

        def counted(self, *args, _original=original):
            if sys._getframe(1).f_code.co_filename == training.__file__:
                reads["n"] += 1
            return _original(self, *args)

        monkeypatch.setattr(torch.Tensor, name, counted)
    phase, _ = _quadratic_phase(n_epochs=3, tol=0.0)
    config = make_config("tiny", batch_size=4, max_grad_norm=1.0)  # 16 batches an epoch
    PhaseRunner(torch.Generator().manual_seed(0)).run(phase, config, imit_logger.configure(format_strs=[]), False)
    assert 0 < reads["n"] <= 3 * 3


@pytest.fixture(scope="module")
def demos() -> list[types.Trajectory]:
    return input_affine.demonstrations(n_episodes=2, seed=5)


def test_controller_phases_leave_the_dynamics_frozen(demos) -> None:
    torch.set_num_threads(1)
    model = RMBIL(demos, rng=np.random.default_rng(0), **TINY)
    model.train_dynamics(progress_bar=False)
    model.dynamics.zero_grad(set_to_none=True)
    before = {k: v.clone() for k, v in model.dynamics.state_dict().items()}
    controller_before = [p.clone() for p in model.controller.parameters()]
    model.train_controller(progress_bar=False)
    model.train_robust(progress_bar=False)
    for key, value in model.dynamics.state_dict().items():
        torch.testing.assert_close(value, before[key], rtol=0, atol=0)
    assert all(p.grad is None for p in model.dynamics.parameters())  # no gradient flowed into f_theta's weights
    assert any(not torch.equal(a, b) for a, b in zip(controller_before, model.controller.parameters(), strict=True))
    assert all(p.requires_grad for p in model.dynamics.parameters())  # unfrozen again afterwards


def test_action_consistency_pulls_the_controller_towards_the_experts_actions(demos) -> None:
    torch.set_num_threads(1)
    base = RMBIL(demos, rng=np.random.default_rng(0), **TINY)
    base.train_dynamics(progress_bar=False)
    mse = {}
    for weight in (0.0, 10.0):
        model = base.with_settings(action_consistency=weight, controller_epochs=15)
        result = model.train_controller(progress_bar=False)
        mse[weight] = result.metrics["rmbil/implied_action_mse"]
    assert mse[10.0] < 0.5 * mse[0.0], mse


def test_windows_never_cross_a_trajectory_boundary() -> None:
    trajs = [
        types.Trajectory(
            obs=np.full((6, 1), 10.0 * k, np.float32) + np.arange(6)[:, None], acts=np.zeros((5, 1)), infos=None, terminal=True
        )
        for k in range(3)
    ]
    data = WindowDataset.build(trajs, 3, Normalizer(1), Normalizer(1), torch.device("cpu"))
    states, _ = data.windows(data.starts, 3)
    assert len(data.starts) == 3 * (5 - 3 + 1)
    assert torch.all(torch.diff(states[..., 0], dim=1) == 1)  # consecutive steps of one trajectory only
    assert torch.all(data.states[data.pairs + 1, 0] - data.states[data.pairs, 0] == 1)


def test_heldout_loss_is_none_without_held_out_items_and_fixed_draws_with_them() -> None:
    def loss_fn(batch: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        return batch.float().mean() + torch.rand((), generator=gen)

    assert training.heldout_loss(None, loss_fn, 4) is None
    assert training.heldout_loss(torch.arange(0), loss_fn, 4) is None
    validate = training.heldout_loss(torch.arange(10), loss_fn, 4)
    assert validate is not None and validate() == validate()  # re-seeded: the same draws every call


def test_early_stopping_keeps_the_best_held_out_epoch() -> None:
    layer = torch.nn.Linear(1, 1, bias=False)
    torch.nn.init.constant_(layer.weight, 1.0)
    # The training loss pulls the weight to 0, while the held-out loss is best at weight 0.5: it improves, then worsens.
    val = lambda: float((layer.weight.detach() - 0.5).abs().sum())  # noqa: E731
    phase = Phase("toy", layer, 0.05, 200, 0.0, torch.arange(64), lambda idx: (layer.weight**2).sum(), validation=val)
    result = _run(phase, patience=3, min_improvement=0.0)
    assert result.status == "plateau" and result.epochs == result.best_epoch + 3 and result.epochs < 200
    assert val() == pytest.approx(result.val_loss) and val() < 0.1  # the weights of the best epoch were restored
    off = Phase("toy", layer, 0.05, 20, 0.0, torch.arange(64), lambda idx: (layer.weight**2).sum(), validation=val)
    assert _run(off, patience=0).status == "max_epochs"  # patience 0: the held-out loss is only logged


def test_held_out_split_holds_out_the_tail_of_every_trajectory() -> None:
    from sb3_rmbil.dataset import split_heldout

    trajs = [types.Trajectory(np.arange(42.0).reshape(21, 2), np.zeros((20, 1)), None, True) for _ in range(3)]
    train, held = split_heldout(trajs, 0.25, horizon=4)
    assert len(train) == len(held) == 3 and [len(t.acts) for t in train] == [15] * 3 and [len(t.acts) for t in held] == [5] * 3
    assert np.array_equal(train[0].obs[-1], held[0].obs[0]) and held[0].terminal and not train[0].terminal
    short = types.Trajectory(np.zeros((11, 2)), np.zeros((10, 1)), None, True)
    assert split_heldout([short], 0.1, horizon=4) == ([short], [])  # a 1-step tail cannot hold a window
    assert split_heldout(trajs, 0.0, horizon=4) == (trajs, [])


def test_rmbil_trains_on_the_split_and_stops_on_held_out_loss() -> None:
    trajs = input_affine.demonstrations(6, seed=0)
    model = RMBIL(trajs, rng=np.random.default_rng(0), device="cpu", validation_fraction=0.2, patience=2, **TINY)
    steps = len(trajs[0].acts)
    assert model._val is not None and len(model._data.starts) == 6 * (int(0.8 * steps) - 4 + 1)
    assert len(model._val.starts) == 6 * (steps - int(0.8 * steps) - 4 + 1)
    history = model.train(dynamics_epochs=30, progress_bar=False)
    dynamics = history[0]
    assert dynamics.best_epoch is not None and np.isfinite(dynamics.val_loss)
    assert dynamics.status in ("plateau", "max_epochs", "converged")


def test_step_tolerance_is_a_share_of_one_demonstrated_step(monkeypatch: pytest.MonkeyPatch) -> None:
    trajs = input_affine.demonstrations(3, seed=0)
    seen: list[Phase] = []
    for unit in ("absolute", "step"):
        model = RMBIL(trajs, rng=np.random.default_rng(0), device="cpu", tol_unit=unit, dynamics_tol=0.01, **TINY)
        monkeypatch.setattr(model, "_run", lambda phase, progress_bar: seen.append(phase))
        model.train_dynamics()
    step_var = float(torch.mean(model.controller.step_scale**2))
    assert 0 < step_var < 1  # normalized states move by much less than their spread in one step
    assert seen[0].tol == pytest.approx(0.01) and seen[1].tol == pytest.approx(0.01 * step_var)
    with pytest.raises(ValueError, match="Unknown tolerance unit"):
        make_config("tiny", tol_unit="relative")


def test_fits_and_copies_given_no_logger_leave_no_folders_in_the_temp_dir(tmp_path, monkeypatch) -> None:
    """imitation's ``configure(format_strs=[])`` made an ``imitation-<time>`` folder per call (and a copy of an
    imitation algorithm one with log files); the quiet logger has no folder."""
    import copy
    import tempfile

    from sb3_rmbil import RMBILEnsemble

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    demos = input_affine.demonstrations(n_episodes=2, seed=3)
    model = RMBIL(demos, rng=np.random.default_rng(0), sample_period=0.05, **TINY).learn(progress_bar=False)
    copy.deepcopy(model)
    RMBILEnsemble(demos, n_members=2, sample_period=0.05, **TINY)
    assert list(tmp_path.iterdir()) == [] and training.quiet_logger().get_dir() is None
