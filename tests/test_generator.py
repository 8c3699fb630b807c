"""CVAE trajectory generator (Eq. (20))."""

from __future__ import annotations

import pytest
import torch

from sb3_rmbil.dynamics import ActuatedNeuralODE
from sb3_rmbil.generator import CVAEEnsemble, CVAEGenerator, ReachableGenerator


def test_kl_term_matches_torch_distributions() -> None:
    torch.manual_seed(0)
    gen = CVAEGenerator(3, latent_dim=4, hidden=(16,))
    x, c = torch.randn(8, 3), torch.randn(8, 3)
    _, _, kl = gen.loss(x, c)
    mu, logvar = gen.encode(x, c)
    q = torch.distributions.Normal(mu, torch.exp(0.5 * logvar))
    p = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
    torch.testing.assert_close(kl, torch.distributions.kl_divergence(q, p).sum(-1).mean())


def test_deterministic_reference_is_the_decoder_at_zero_latent() -> None:
    gen = CVAEGenerator(3, latent_dim=2, hidden=(16,))
    c = torch.randn(5, 3)
    torch.testing.assert_close(gen.reference(c, deterministic=True), gen.reference(c, deterministic=True))
    assert not torch.allclose(gen.reference(c, deterministic=False), gen.reference(c, deterministic=False))


def test_generator_reference_tracks_the_demonstrations(affine_mbil) -> None:
    model = affine_mbil
    data = model._data
    with torch.no_grad():
        ref = model.generator.reference(data.states[data.pairs])
    err = torch.mean((ref - data.states[data.pairs + 1]) ** 2).item()
    still = torch.mean((data.states[data.pairs] - data.states[data.pairs + 1]) ** 2).item()
    assert err < 0.2 * still  # better than proposing "stay where you are" (measured: about 0.05x)


def test_ensemble_reference_is_the_mean_of_its_members() -> None:
    torch.manual_seed(0)
    members = [CVAEGenerator(3, latent_dim=2, hidden=(16,)) for _ in range(3)]
    ensemble = CVAEEnsemble(members)
    c = torch.randn(5, 3)
    expected = torch.stack([m.reference(c) for m in members]).mean(0)
    torch.testing.assert_close(ensemble.reference(c), expected)
    assert not torch.allclose(members[0].reference(c), expected)  # the members differ: the mean is not one of them


def test_ensemble_loss_trains_each_member_on_its_own_loss() -> None:
    torch.manual_seed(0)
    ensemble = CVAEEnsemble([CVAEGenerator(3, latent_dim=2, hidden=(16,)) for _ in range(2)])
    x, c = torch.randn(8, 3), torch.randn(8, 3)
    torch.manual_seed(1)
    ensemble.loss(x, c)[0].backward()
    joint = [p.grad.clone() for p in ensemble.parameters()]
    ensemble.zero_grad()
    torch.manual_seed(1)  # the same draws of z, member by member
    for member in ensemble.members:
        (member.loss(x, c)[0] / 2).backward()
    for a, p in zip(joint, ensemble.parameters(), strict=True):
        torch.testing.assert_close(a, p.grad)


def test_ensemble_refuses_no_members_or_mixed_sizes() -> None:
    with pytest.raises(ValueError, match="at least one"):
        CVAEEnsemble([])
    with pytest.raises(ValueError, match="share"):
        CVAEEnsemble([CVAEGenerator(3, latent_dim=2, hidden=(8,)), CVAEGenerator(3, latent_dim=4, hidden=(8,))])


def test_reachable_reference_is_the_model_step_under_the_clamped_action() -> None:
    torch.manual_seed(0)
    dynamics = ActuatedNeuralODE(3, 2, hidden=(16,))
    gen = ReachableGenerator(3, 2, dynamics, sample_period=0.1, hidden=(16,))
    gen.action_low.fill_(-0.01)
    gen.action_high.fill_(0.01)
    c = torch.randn(6, 3)
    u = gen.action(c)
    assert torch.all(u.abs() <= 0.01) and torch.any(gen.action_net(c).abs() > 0.01)
    torch.testing.assert_close(gen.reference(c), dynamics.step(c, u, 0.1))
    assert all(name.startswith("action_net.") for name, _ in gen.named_parameters())  # the model is not its own
    _, _, action_error = gen.loss(torch.randn(6, 3), c, actions=torch.zeros(6, 2))
    assert action_error > 0
    with pytest.raises(ValueError, match="pass actions"):
        gen.loss(torch.randn(6, 3), c)
    with pytest.raises(ValueError, match="kind"):
        CVAEEnsemble([gen, CVAEGenerator(3, latent_dim=1, hidden=(8,))])
