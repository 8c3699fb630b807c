"""The training loop shared by RMBIL's phases (Algorithm 1): epochs of batches, schedule, tolerance stop, early stopping
on a held-out loss, divergence guard.

Each phase of :class:`~sb3_rmbil.rmbil.RMBIL` (dynamics, controller, robust refinement, generator) is described by a
:class:`Phase` (what to train, on which windows, with which loss) and run by :class:`PhaseRunner`, which owns what the
phases share: the epoch structure and learning-rate schedule of the configuration, the random generator, the logger
and the count of logged epochs. A finished phase is a :class:`PhaseResult`. :func:`quiet_logger` is the logger of a fit
that was given none.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import torch
import tqdm
from imitation.util import logger as imit_logger
from stable_baselines3.common import logger as sb_logger
from torch import nn

from sb3_rmbil.presets import RMBILConfig

#: A phase is stopped as diverged when its epoch loss exceeds this multiple of its first epoch's loss.
DIVERGENCE_FACTOR = 1e3


def quiet_logger() -> imit_logger.HierarchicalLogger:
    """imitation's logger with no output and no folder, for a fit (or a copy of one) given no logger.

    ``imitation.util.logger.configure(format_strs=[])`` would make a new ``imitation-<time>`` folder in the temp dir
    at every call and never remove it (imitation 1.0.1). This one records and dumps like it and writes nothing; only
    its ``accumulate_means``, which needs a folder and which RMBIL does not use, is unavailable.
    """
    return imit_logger.HierarchicalLogger(sb_logger.Logger(folder=None, output_formats=[]), format_strs=[])


#: The loss of one batch of training indices (a scalar tensor).
LossFn = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class PhaseResult:
    """What one training phase did.

    Attributes:
        phase: ``"dynamics"``, ``"controller"``, ``"robust"``, ``"generator"`` or ``"generator_closed_loop"``.
        epochs: Epochs completed.
        loss: Epoch-mean loss of the last good epoch (``nan`` if none).
        status: ``"converged"`` (loss below tolerance), ``"plateau"`` (the held-out loss stopped improving for
            ``patience`` epochs), ``"max_epochs"``, ``"diverged"``, ``"skipped"`` or ``"reused"`` (the part came
            trained from another model, see :meth:`sb3_rmbil.RMBIL.from_parts`).
        seconds: Wall-clock time.
        batches: Gradient steps taken.
        metrics: Last logged diagnostics of the phase.
        best_epoch: With a held-out loss, the epoch (1-based) whose weights were kept; None without.
        val_loss: The held-out loss of the kept weights (``nan`` without held-out data).
    """

    phase: str
    epochs: int
    loss: float
    status: str
    seconds: float
    batches: int
    metrics: dict[str, float] = dataclasses.field(default_factory=dict)
    best_epoch: int | None = None
    val_loss: float = float("nan")


@dataclass
class Phase:
    """One phase to run.

    Attributes:
        name: The phase's name (``"dynamics"``, ...): its progress bar, log keys and :class:`PhaseResult`.
        module: The network trained (its parameters that require gradients).
        lr: Initial learning rate.
        n_epochs: Epoch cap; 0 skips the phase.
        tol: Stop as soon as an epoch-mean loss is below this (Algorithm 1's ``epsilon``).
        indices: The training items (window starts or transition indices) that batches are drawn from.
        loss_fn: Loss of a batch of indices.
        diagnostics: Measured after every epoch and logged (optional).
        on_epoch: Called with the epoch number before each epoch (the controller's horizon curriculum).
        may_stop: Whether the tolerance may end the phase now (False mid-curriculum).
        weight_decay: Decoupled weight decay (AdamW) when > 0, else Adam.
        validation: The phase's loss on held-out data (no gradients), measured after every epoch. With
            ``patience > 0`` it stops the phase and selects the weights kept; None without held-out data.
    """

    name: str
    module: nn.Module
    lr: float
    n_epochs: int
    tol: float
    indices: torch.Tensor
    loss_fn: LossFn
    diagnostics: Callable[[], dict[str, float]] | None = None
    on_epoch: Callable[[int], None] | None = None
    may_stop: Callable[[], bool] = lambda: True
    weight_decay: float = 0.0
    validation: Callable[[], float] | None = None


class PhaseRunner:
    """Runs :class:`Phase` objects; keeps the batch generator and the count of logged epochs across phases.

    Args:
        generator: Torch generator of the batch draws.
    """

    def __init__(self, generator: torch.Generator) -> None:
        self.generator = generator
        self.logged_epochs = 0

    def _picks(self, cfg: RMBILConfig, n: int, device: torch.device) -> torch.Tensor:
        if cfg.windows_per_epoch is not None:
            return torch.randint(n, (cfg.windows_per_epoch,), generator=self.generator, device=device)
        return torch.randperm(n, generator=self.generator, device=device)

    def run(
        self, phase: Phase, cfg: RMBILConfig, logger: imit_logger.HierarchicalLogger, progress_bar: bool = True
    ) -> PhaseResult:
        """Trains ``phase.module``; on divergence restores the weights of the last good epoch and warns.

        Args:
            phase: What to train.
            cfg: Batch size, ``windows_per_epoch``, learning-rate decay, gradient clipping and early stopping
                (``patience``, ``min_improvement``) come from here.
            logger: Per-epoch losses and diagnostics are recorded under ``rmbil/...`` and dumped once per epoch.
            progress_bar: Show one tqdm bar for the phase.

        Returns:
            The phase's :class:`PhaseResult`.
        """
        start = time.perf_counter()
        if phase.n_epochs <= 0:
            return PhaseResult(phase.name, 0, float("nan"), "skipped", 0.0, 0)
        params = [p for p in phase.module.parameters() if p.requires_grad]
        if phase.weight_decay:
            optimizer: torch.optim.Optimizer = torch.optim.AdamW(params, lr=phase.lr, weight_decay=phase.weight_decay)
        else:
            optimizer = torch.optim.Adam(params, lr=phase.lr)
        scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_decay_every, gamma=cfg.lr_decay)
        good_state = copy.deepcopy(phase.module.state_dict())
        first_loss, last_loss, status, batches, metrics, epochs_done = None, float("nan"), "max_epochs", 0, {}, 0
        selecting = phase.validation is not None and cfg.patience > 0
        best_val, best_epoch, best_state, stale = float("inf"), None, None, 0
        bar = tqdm.trange(phase.n_epochs, desc=f"RMBIL {phase.name}", disable=not progress_bar, leave=False)
        for epoch in bar:
            picks = self._picks(cfg, len(phase.indices), phase.indices.device)
            if phase.on_epoch is not None:
                phase.on_epoch(epoch)
            # Sums and finiteness stay on the device, read once per epoch: no host sync per batch on a GPU. A batch
            # whose loss or gradient is not finite poisons the rest of its epoch, which is then thrown away whole.
            total = torch.zeros((), dtype=torch.float64, device=phase.indices.device)
            loss_ok = torch.ones((), dtype=torch.bool, device=phase.indices.device)
            grad_ok = torch.ones_like(loss_ok)
            count, bad = 0, None
            for batch in phase.indices[picks].split(cfg.batch_size):
                loss = phase.loss_fn(batch)
                loss_ok &= torch.isfinite(loss)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.max_grad_norm is not None:
                    grad_ok &= torch.isfinite(torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm))
                optimizer.step()
                total += loss.detach().double() * len(batch)
                count += len(batch)
                batches += 1
            if not loss_ok:
                bad = f"the {phase.name} loss became non-finite in epoch {epoch}"
            elif not grad_ok:
                bad = f"the {phase.name} gradients became non-finite in epoch {epoch}"
            epoch_loss = total.item() / max(count, 1)
            if bad is None and first_loss is not None and epoch_loss > DIVERGENCE_FACTOR * first_loss:
                bad = f"the {phase.name} loss diverged to {epoch_loss:.3g} (first epoch {first_loss:.3g}) in epoch {epoch}"
            if bad is not None:
                phase.module.load_state_dict(good_state)
                status = "diverged"
                message = (
                    f"RMBIL stopped the {phase.name} phase: {bad}. The weights of the last good epoch were restored. "
                    f"Try a smaller {phase.name}_lr, a shorter horizon, or a smaller max_grad_norm."
                )
                warnings.warn(message, RuntimeWarning, stacklevel=3)
                logger.log(message)
                break
            first_loss = epoch_loss if first_loss is None else first_loss
            last_loss = epoch_loss
            good_state = copy.deepcopy(phase.module.state_dict())
            epochs_done = epoch + 1
            metrics = {f"rmbil/{phase.name}_loss": epoch_loss, f"rmbil/{phase.name}_lr": optimizer.param_groups[0]["lr"]}
            if phase.validation is not None:
                val = phase.validation()
                metrics[f"rmbil/{phase.name}_val_loss"] = val
                if val < best_val * (1 - cfg.min_improvement) or best_epoch is None:
                    best_val, best_epoch, stale = val, epoch + 1, 0
                    best_state = good_state if selecting else None
                else:
                    stale += 1
            if phase.diagnostics is not None:
                metrics.update(phase.diagnostics())
            self._log(logger, metrics, epoch)
            bar.set_postfix(loss=f"{epoch_loss:.3g}")
            if epoch_loss < phase.tol and phase.may_stop():
                status = "converged"
                break
            if selecting and stale >= cfg.patience and phase.may_stop():
                status = "plateau"
                break
            scheduler.step()
        bar.close()
        if selecting and best_state is not None and status != "converged":
            phase.module.load_state_dict(best_state)  # the weights of the best held-out epoch
        else:
            best_epoch, best_val = (epochs_done or None, metrics.get(f"rmbil/{phase.name}_val_loss", float("nan")))
        return PhaseResult(
            phase.name, epochs_done, last_loss, status, time.perf_counter() - start, batches, metrics, best_epoch, best_val
        )

    def _log(self, logger: imit_logger.HierarchicalLogger, metrics: dict[str, float], epoch: int) -> None:
        for key, value in metrics.items():
            logger.record(key, value)
        logger.record("rmbil/phase_epoch", epoch)
        logger.dump(self.logged_epochs)
        self.logged_epochs += 1


#: Held-out items scored after each epoch (a fixed random subset when there are more).
VALIDATION_ITEMS = 4096


def heldout_loss(
    items: torch.Tensor | None, loss_fn: Callable[[torch.Tensor, torch.Generator], torch.Tensor], batch_size: int
) -> Callable[[], float] | None:
    """A :attr:`Phase.validation`: the mean of ``loss_fn(indices, generator)`` over ``items`` (held-out window starts
    or pairs; at most :data:`VALIDATION_ITEMS` of them, the same ones every time), without gradients; None (no
    validation) when there are no ``items``.

    The generator is re-seeded at every call, so that a loss with noise (the robust phase) compares epochs on the
    same draws.
    """
    if items is None or len(items) == 0:
        return None
    device = items.device
    if len(items) > VALIDATION_ITEMS:
        pick = torch.Generator(device=device).manual_seed(54321)
        items = items[torch.randperm(len(items), generator=pick, device=device)[:VALIDATION_ITEMS]]

    @torch.no_grad()
    def validate() -> float:
        gen = torch.Generator(device=device).manual_seed(98765)
        return sum(loss_fn(b, gen).item() * len(b) for b in items.split(batch_size)) / len(items)

    return validate


@contextlib.contextmanager
def frozen(modules: Sequence[nn.Module]) -> Iterator[None]:
    """Freezes ``modules`` (no gradients to their parameters) and restores each parameter's flag afterwards."""
    saved = [[p.requires_grad for p in m.parameters()] for m in modules]
    for m in modules:
        m.requires_grad_(False)
    try:
        yield
    finally:
        for m, flags in zip(modules, saved, strict=True):
            for p, flag in zip(m.parameters(), flags, strict=True):
                p.requires_grad_(flag)
