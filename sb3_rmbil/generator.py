"""The reference generators: the CVAE of the paper (Sec. III-D, Eq. (20)) and, beyond it, a reachable generator.

The encoder ``q_psi_e(z | x_t, c)`` and decoder ``p_psi_d(x_t | z, c)`` are conditioned on the previous state
``c = x_{t-1}``; the prior ``p(z | c)`` is the standard normal. At inference only the decoder runs: fed the current
state as ``c``, it proposes the next reference state ``x_r(t+1)`` for the tracking controller.

The decoder predicts the step ``x_t - c`` scaled by its per-dimension spread in the demonstrations (a buffer), so the
reconstruction term of Eq. (20) is a unit-variance Gaussian log-likelihood in those units and the reference stays
anchored to the current state.

Beyond the paper, :class:`ReachableGenerator` (``generator_kind="reachable"``) proposes ``x_r(t+1) = f_theta(c,
a_psi(c))``: the frozen Neural ODE one sample ahead under an action that a network proposes, so every reference is
one the learned model can reach in one step. :data:`GENERATORS` names both.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from sb3_rmbil.controller import clamp_actions
from sb3_rmbil.networks import mlp
from sb3_rmbil.registry import Registry

if TYPE_CHECKING:  # pragma: no cover
    from sb3_rmbil.dynamics import ActuatedNeuralODE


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
        self, x: torch.Tensor, c: torch.Tensor, kl_weight: float = 1.0, actions: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The negative ELBO of Eq. (20), averaged over the batch.

        Args:
            x: Current states ``x_t``, ``(batch, state_dim)``.
            c: Conditions ``x_{t-1}``, ``(batch, state_dim)``.
            kl_weight: Weight of the KL term (1 is Eq. (20)).
            actions: The demonstrated actions taken at ``c`` (unused: the CVAE models states only; accepted so that
                every generator of :data:`GENERATORS` is trained by one call).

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
        if any((type(m), m.state_dim, m.latent_dim) != (type(first), first.state_dim, first.latent_dim) for m in members):
            raise ValueError("The members of a generator ensemble must share their kind, state size and latent size.")
        self.state_dim, self.latent_dim = first.state_dim, first.latent_dim
        self.members = nn.ModuleList(members)

    def loss(
        self, x: torch.Tensor, c: torch.Tensor, kl_weight: float = 1.0, actions: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The mean over members of each one's loss (:meth:`CVAEGenerator.loss`) on the same batch.

        A member's gradient is that of its own loss (divided by the number of members, which Adam does not see), so
        training the ensemble on this loss trains each member alone on the same batches.

        Returns:
            ``(loss, reconstruction, kl)``, each a mean over members.
        """
        terms = [m.loss(x, c, kl_weight, actions) for m in self.members]
        loss, recon, kl = (torch.stack(t).mean() for t in zip(*terms, strict=True))
        return loss, recon, kl

    def reference(self, c: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """The mean of the members' proposed ``x_r(t+1)`` (each with its own ``z``)."""
        return torch.stack([m.reference(c, deterministic) for m in self.members]).mean(dim=0)


class ReachableGenerator(nn.Module):
    """Beyond the paper: ``x_r(t+1) = f_theta(c, a_psi(c))``, the frozen Neural ODE one sample ahead under a proposed
    action (``generator_kind="reachable"``).

    Why: on PointMaze the CVAE's reference, a free regression of the next state, generalizes worse off the
    demonstrations than BC's state-to-action network, while the same fit's controller reaches every goal when its
    reference is the Neural ODE stepped under the expert's action (``benchmarks/results/maze_generator_shape``). This
    generator learns the action instead of the state and lets the model turn it into the reference, so a reference
    is always one step the learned model can make, and ``K_n`` still scales the tracking error at inference.

    The action network ``a_psi`` acts in normalized units, clamped to the actuator bounds (buffers, set by the
    trainer) before the model step. Its loss has two terms: the reconstruction term of Eq. (20) through the model
    (the demonstrated next state against ``f_theta(c, a_psi(c))``, in units of the step's spread) and the squared
    error of ``a_psi(c)`` to the demonstrated action. The model is held by reference, not as a submodule, so a model
    file stores it once and the generator trains only ``a_psi``.

    Args:
        state_dim: Size of the state.
        action_dim: Size of the action.
        dynamics: The trained Neural ODE (frozen while this generator trains).
        sample_period: The zero-order-hold interval of one step (the trainer's ``sample_period``).
        hidden: Hidden widths of ``a_psi``.
        activation: Hidden activation name.
    """

    #: No latent: the proposal is deterministic (``deterministic=False`` gives the same reference).
    latent_dim = 0

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        dynamics: ActuatedNeuralODE,
        sample_period: float,
        hidden: Sequence[int] = (320, 320),
        activation: str = "elu",
    ):
        super().__init__()
        self.state_dim, self.action_dim, self.sample_period = state_dim, action_dim, sample_period
        self._dynamics = (dynamics,)  # a tuple, so that nn.Module does not register (and save) the model twice
        self.action_net = mlp(state_dim, action_dim, hidden, activation)
        self.register_buffer("step_scale", torch.ones(state_dim))
        self.register_buffer("action_low", torch.full((action_dim,), -torch.inf))
        self.register_buffer("action_high", torch.full((action_dim,), torch.inf))

    @property
    def dynamics(self) -> ActuatedNeuralODE:
        """The Neural ODE that turns a proposed action into the reference."""
        return self._dynamics[0]

    def action(self, c: torch.Tensor) -> torch.Tensor:
        """``a_psi(c)``: the proposed action in normalized units, clamped to the actuator bounds."""
        return clamp_actions(self.action_net(c), (self.action_low, self.action_high))

    def reference(self, c: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """Proposes ``x_r(t+1) = f_theta(c, a_psi(c))`` (``deterministic`` is accepted for the common interface)."""
        return self.dynamics.step(c, self.action(c), self.sample_period)

    def loss(
        self, x: torch.Tensor, c: torch.Tensor, kl_weight: float = 1.0, actions: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The reconstruction term of Eq. (20) through the model plus the action term, averaged over the batch.

        Args:
            x: Demonstrated next states, ``(batch, state_dim)``.
            c: Current states, ``(batch, state_dim)``.
            kl_weight: Unused (there is no latent).
            actions: Demonstrated actions at ``c`` in normalized units, ``(batch, action_dim)``.

        Returns:
            ``(loss, reconstruction, action_error)``.

        Raises:
            ValueError: Without ``actions``.
        """
        if actions is None:
            raise ValueError("A reachable generator learns the demonstrated actions: pass actions to loss().")
        raw = self.action_net(c)  # the action term sees the unclamped output, so it has a gradient beyond a bound
        u = clamp_actions(raw, (self.action_low, self.action_high))
        recon = 0.5 * (((x - self.dynamics.step(c, u, self.sample_period)) / self.step_scale) ** 2).sum(-1).mean()
        action_error = 0.5 * ((raw - actions) ** 2).sum(-1).mean()
        return recon + action_error, recon, action_error


#: Any generator a policy can track: one CVAE, one reachable generator, or an ensemble of either.
Generator = CVAEGenerator | ReachableGenerator | CVAEEnsemble


def _cvae(*, state_dim: int, hidden: Sequence[int], activation: str, latent_dim: int, **_: Any) -> CVAEGenerator:
    return CVAEGenerator(state_dim, latent_dim, hidden, activation)


def _reachable(
    *,
    state_dim: int,
    action_dim: int,
    dynamics: ActuatedNeuralODE,
    sample_period: float,
    hidden: Sequence[int],
    activation: str,
    **_: Any,
) -> ReachableGenerator:
    return ReachableGenerator(state_dim, action_dim, dynamics, sample_period, hidden, activation)


#: The kinds of reference generator (``generator_kind``): the paper's CVAE, or the reachable generator. Each entry
#: builds one fresh generator from the keyword arguments of :func:`make_generator`, ignoring those it does not use.
GENERATORS: Registry[Callable[..., nn.Module]] = Registry("generator kind", {"cvae": _cvae, "reachable": _reachable})


def make_generator(
    kind: str,
    members: int,
    state_dim: int,
    action_dim: int,
    dynamics: ActuatedNeuralODE,
    sample_period: float,
    hidden: Sequence[int],
    activation: str = "elu",
    latent_dim: int = 8,
) -> Generator:
    """``members`` fresh generators of ``kind`` (:data:`GENERATORS`), one module or their :class:`CVAEEnsemble`.

    Args:
        kind: ``"cvae"`` or ``"reachable"``.
        members: How many (their references are averaged when more than one).
        state_dim: Size of the state.
        action_dim: Size of the action (the reachable generator's output).
        dynamics: The Neural ODE (the reachable generator's model; unused by the CVAE).
        sample_period: One step's interval (the reachable generator's).
        hidden: Hidden widths of the networks.
        activation: Hidden activation name.
        latent_dim: Size of the CVAE's latent (unused by the reachable generator).

    Raises:
        ValueError: For an unknown kind.
    """
    build = GENERATORS.get(kind)
    args = dict(
        state_dim=state_dim,
        action_dim=action_dim,
        dynamics=dynamics,
        sample_period=sample_period,
        hidden=hidden,
        activation=activation,
        latent_dim=latent_dim,
    )
    parts = [build(**args) for _ in range(members)]
    return parts[0] if members == 1 else CVAEEnsemble(parts)


@torch.no_grad()
def set_statistics(
    generator: Generator, step_scale: torch.Tensor, action_bounds: tuple[torch.Tensor, torch.Tensor] | None
) -> None:
    """Gives every part of ``generator`` the demonstrations' step spread (normalized state) and, for a reachable
    generator, the normalized actuator bounds (None: unbounded)."""
    for part in generator.modules():
        if isinstance(part, (CVAEGenerator, ReachableGenerator)):
            part.step_scale.copy_(step_scale)
        if isinstance(part, ReachableGenerator) and action_bounds is not None:
            part.action_low.copy_(action_bounds[0])
            part.action_high.copy_(action_bounds[1])
