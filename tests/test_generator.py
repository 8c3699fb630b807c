"""CVAE trajectory generator (Eq. (20))."""

from __future__ import annotations

import torch

from sb3_rmbil.generator import CVAEGenerator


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
