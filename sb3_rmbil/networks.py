"""Small building blocks shared by the dynamics, controller and generator networks, and their activation registry."""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn

from sb3_rmbil.registry import Registry

#: Registry of hidden-layer activations, looked up by name. The paper uses ELU throughout (appendix C.2): smooth
#: activations keep the ODE's vector field differentiable, which the adjoint method and adaptive solvers rely on.
ACTIVATIONS: Registry[type[nn.Module]] = Registry(
    "activation",
    {
        "elu": nn.ELU,
        "tanh": nn.Tanh,
        "softplus": nn.Softplus,
        "silu": nn.SiLU,
        "relu": nn.ReLU,
        "leakyrelu": nn.LeakyReLU,
    },
)


def get_activation(name: str) -> type[nn.Module]:
    """Returns the activation class registered as ``name``.

    Raises:
        ValueError: If ``name`` is not in :data:`ACTIVATIONS`.
    """
    return ACTIVATIONS.get(name)


def mlp(
    in_dim: int,
    out_dim: int,
    hidden: Sequence[int],
    activation: str = "elu",
    last_layer_gain: float = 1.0,
) -> nn.Sequential:
    """A plain multilayer perceptron.

    Args:
        in_dim: Input size.
        out_dim: Output size.
        hidden: Width of each hidden layer.
        activation: Name of the hidden activation, see :data:`ACTIVATIONS`.
        last_layer_gain: Scale applied to the default initialisation of the output layer; a small value starts the
            network near zero output (useful for a vector field or a residual).

    Returns:
        The network.
    """
    act = get_activation(activation)
    layers: list[nn.Module] = []
    prev = in_dim
    for width in hidden:
        layers += [nn.Linear(prev, width), act()]
        prev = width
    out = nn.Linear(prev, out_dim)
    if last_layer_gain != 1.0:
        out.weight.data.mul_(last_layer_gain)
        out.bias.data.mul_(last_layer_gain)
    layers.append(out)
    return nn.Sequential(*layers)
