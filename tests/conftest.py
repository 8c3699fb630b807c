"""Shared fixtures: single-threaded torch (as imitation's test-suite does), a private temp dir, a seeded rng, trained
toy models."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator

import numpy as np
import pytest
import torch

from sb3_rmbil import RMBIL
from tests import input_affine


@pytest.fixture(autouse=True, scope="session")
def _single_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(autouse=True, scope="session")
def _private_tempdir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """This process's temp files go under pytest's base temp, which pytest prunes (it keeps the last 3 runs).

    gymnasium-robotics 1.2.4 writes each PointMaze model to ``<tempdir>/ant_maze<time>.xml`` and never removes it
    (fixed upstream after 1.2.4, Gymnasium-Robotics PR #308), so without this every test run left 22 files in /tmp.
    Only ``tempfile.tempdir`` is set, not ``TMPDIR``: Ray's socket paths must stay short.
    """
    before = tempfile.tempdir
    tempfile.tempdir = str(tmp_path_factory.mktemp("tempfile"))
    yield
    tempfile.tempdir = before


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def affine_demos():
    """Stochastic expert demonstrations on the known input-affine system."""
    return input_affine.demonstrations(n_episodes=12, seed=0)


#: Hyperparameters of the toy fits: small networks, tens of seconds on one core.
TOY = dict(
    dynamics_hidden=(64, 64),
    controller_hidden=(64, 64),
    generator_hidden=(64, 64),
    latent_dim=2,
    horizon=8,
    batch_size=128,
    dynamics_lr=3e-3,
    controller_lr=2e-3,
    generator_lr=2e-3,
    lr_decay_every=15,
    dynamics_epochs=30,
    controller_epochs=15,
    robust_epochs=0,
    generator_epochs=20,
    sigma_x=0.0,
    gain=1.0,
    action_consistency=0.0,  # the paper's losses only: these tests check its propositions
    # No closed-loop refinement of the generator: the fixtures below retrain the controller after train(), and a
    # generator refined for the earlier controller then leads the new one astray (RMBIL -46 under the push, where
    # doing nothing scores -42 and the unrefined generator -26).
    generator_closed_loop_epochs=0,
    windows_per_epoch=None,
    # The paper's absolute tolerance, as when these tests were measured: the controller stops after 11 epochs at 1e-4.
    # With the default's step tolerance it runs all 15, and the MBIL fit scores 0.70 instead of 0.93.
    tol_unit="absolute",
    dynamics_tol=1e-4,
    controller_tol=1e-4,
    robust_tol=1e-4,
)


@pytest.fixture(scope="session")
def affine_mbil(affine_demos) -> RMBIL:
    """An MBIL fit (phases 1, 2 and the generator) on the input-affine system."""
    torch.set_num_threads(1)
    env = input_affine.InputAffineEnv()
    model = RMBIL(
        affine_demos,
        observation_space=env.observation_space,
        action_space=env.action_space,
        rng=np.random.default_rng(1),
        sample_period=input_affine.DT,
        device="cpu",
        **TOY,
    )
    model.train(progress_bar=False)
    return model


@pytest.fixture(scope="session")
def affine_pair(affine_mbil) -> tuple[RMBIL, RMBIL]:
    """``(mbil, rmbil)`` sharing dynamics and phase-2 controller; each then gets the same number of extra epochs,
    without noise (MBIL) and with noise injection (RMBIL)."""
    torch.set_num_threads(1)
    extra = 15
    mbil = affine_mbil.with_settings()
    rmbil = affine_mbil.with_settings(sigma_x=0.25, noise_mode="every_step", noise_target="state")
    mbil.train_controller(extra, progress_bar=False)
    rmbil.train_robust(extra, progress_bar=False)
    return mbil, rmbil
