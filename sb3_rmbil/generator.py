"""The CVAE trajectory generator (paper Sec. III-D, Eq. (20)).

The encoder ``q_psi_e(z | x_t, c)`` and decoder ``p_psi_d(x_t | z, c)`` are conditioned on the previous state
``c = x_{t-1}``; the prior ``p(z | c)`` is the standard normal. At inference only the decoder runs: fed the current
state as ``c``, it proposes the next reference state ``x_r(t+1)`` for the tracking controller.

The decoder predicts the step ``x_t - c`` scaled by its per-dimension spread in the demonstrations (a buffer), so the
reconstruction term of Eq. (20) is a unit-variance Gaussian log-likelihood in those units and the reference stays
anchored to the current state.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from sb3_rmbil.networks import mlp


class CVAEGenerator(nn.Module):
    """Conditional VAE over the next state.

    Args:
        state_dim: Size of the state.
        latent_dim: Size of ``z`` (paper: 5 to 10).
        hidden: Width of each hidden layer of the encoder and decoder (paper: two layers of 320).
        activation: Hidden activation name.
    """

    def __init__(self, state_dim: int, latent_dim: int = 8, hidden: Sequence[int] = (320, 320), activation: str = "elu"):
        super().__init__()
        self.state_dim, self.latent_dim = state_dim, latent_dim
        self.encoder = mlp(2 * state_dim, 2 * latent_dim, hidden, activation)
        self.decoder = mlp(latent_dim + state_dim, state_dim, hidden, activation)
        self.register_buffer("step_scale", torch.ones(state_dim))

    def encode(self, x: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``q(z | x, c)``: mean and log-variance of the approximate posterior."""
        mu, logvar = self.encoder(torch.cat([x, c], dim=-1)).chunk(2, dim=-1)
        return mu, logvar.clamp(-12.0, 8.0)

    def decode(self, z: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """Mean of ``p(x | z, c)``: the proposed next state."""
        return c + self.step_scale * self.decoder(torch.cat([z, c], dim=-1))

    def loss(
        self, x: torch.Tensor, c: torch.Tensor, kl_weight: float = 1.0
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The negative ELBO of Eq. (20), averaged over the batch.

        Args:
            x: Current states ``x_t``, ``(batch, state_dim)``.
            c: Conditions ``x_{t-1}``, ``(batch, state_dim)``.
            kl_weight: Weight of the KL term (1 is Eq. (20)).

        Returns:
            ``(loss, reconstruction, kl)``.
        """
        mu, logvar = self.encode(x, c)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        recon = 0.5 * (((x - self.decode(z, c)) / self.step_scale) ** 2).sum(-1).mean()
        kl = 0.5 * (mu**2 + logvar.exp() - 1.0 - logvar).sum(-1).mean()
        return recon + kl_weight * kl, recon, kl

    def reference(self, c: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """Proposes ``x_r(t+1)`` from the current state ``c``, with ``z = 0`` or ``z ~ N(0, I)``."""
        shape = (*c.shape[:-1], self.latent_dim)
        z = torch.zeros(shape, dtype=c.dtype, device=c.device) if deterministic else torch.randn(shape, device=c.device)
        return self.decode(z, c)


class CVAEEnsemble(nn.Module):
    """Several CVAEs, each trained alone, whose references are averaged (beyond the paper).

    Why: on Hopper, CVAEs trained on one fit's pairs with different initial weights gave that fit's same Neural ODE
    and controller normalized returns from 0.21 to 0.99, and their held-out errors could not tell the good ones apart.
    The mean reference of 5 was at least their mean in 8 of 9 harness cells; it does not save a fit whose every CVAE
    fails (``docs/results.md``, "An ensemble of CVAEs inside one fit"). Each member keeps its own loss of Eq. (20) and
    its own draws of ``z``; only the reference the controller tracks is their mean.

    Args:
        members: CVAEs of one state size and latent size.

    Raises:
        ValueError: For no members or members of different sizes.
    """

    def __init__(self, members: Sequence[CVAEGenerator]):
        super().__init__()
        if not members:
            raise ValueError("A CVAE ensemble needs at least one member.")
        first = members[0]
        if any((m.state_dim, m.latent_dim) != (first.state_dim, first.latent_dim) for m in members):
            raise ValueError("The members of a CVAE ensemble must share their state and latent sizes.")
        self.state_dim, self.latent_dim = first.state_dim, first.latent_dim
        self.members = nn.ModuleList(members)

    def loss(
        self, x: torch.Tensor, c: torch.Tensor, kl_weight: float = 1.0
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The mean over members of each one's negative ELBO (:meth:`CVAEGenerator.loss`) on the same batch.

        A member's gradient is that of its own loss (divided by the number of members, which Adam does not see), so
        training the ensemble on this loss trains each member alone on the same batches.

        Returns:
            ``(loss, reconstruction, kl)``, each a mean over members.
        """
        terms = [m.loss(x, c, kl_weight) for m in self.members]
        loss, recon, kl = (torch.stack(t).mean() for t in zip(*terms, strict=True))
        return loss, recon, kl

    def reference(self, c: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """The mean of the members' proposed ``x_r(t+1)`` (each with its own ``z``)."""
        return torch.stack([m.reference(c, deterministic) for m in self.members]).mean(dim=0)
