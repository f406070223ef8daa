"""Building blocks shared by the feature extractors: activations by name, MLPs, masked pooling.

Activations are named by strings (not classes) so that ``policy_kwargs`` can come from YAML/CLI configs.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from sb3_flatland.errors import InvalidNetConfigError


#: Activation names accepted by :func:`get_activation` (and every ``activation=`` argument in this package).
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
}


def get_activation(name: str) -> type[nn.Module]:
    """Return the activation module class registered under ``name``.

    :param name: one of :data:`ACTIVATIONS` (lower case, e.g. ``"tanh"``).
    :return: the class (e.g. ``nn.Tanh``); instantiate it with no arguments.
    :raises InvalidNetConfigError: (a ``ValueError``) for an unknown name, listing the known ones.
    """
    try:
        return ACTIVATIONS[name]
    except (KeyError, TypeError):  # TypeError: unhashable, e.g. a list from a malformed config
        raise InvalidNetConfigError(
            f"unknown activation {name!r}; known: {', '.join(ACTIVATIONS)}"
        ) from None


def check_widths(widths: Sequence[int], what: str = "net_arch") -> tuple[int, ...]:
    """Validate a list of layer widths and return it as a tuple.

    :param widths: positive ints.
    :param what: the argument's name, used in the error message.
    :raises InvalidNetConfigError: if a width is not a positive int.
    """
    widths = tuple(widths)
    for w in widths:
        # bool is an int subclass; True as a width is certainly a config mistake.
        if isinstance(w, bool) or not isinstance(w, int) or w <= 0:
            raise InvalidNetConfigError(f"{what} must hold positive ints, got {widths!r}")
    return widths


def mlp(in_dim: int, widths: Sequence[int], activation: str) -> nn.Sequential:
    """A stack of ``Linear -> activation`` layers, one per entry of ``widths``.

    Every layer, the last included, is followed by the activation: the result feeds SB3's policy and
    value heads, which add their own linear output layers.

    :param in_dim: size of the last input axis.
    :param widths: output width of each layer; empty gives an identity (empty ``nn.Sequential``).
    :param activation: activation name, see :data:`ACTIVATIONS`.
    :return: module mapping ``(..., in_dim)`` to ``(..., widths[-1])`` (or ``(..., in_dim)`` if empty).
    """
    act = get_activation(activation)
    layers: list[nn.Module] = []
    for width in check_widths(widths):
        layers += [nn.Linear(in_dim, width), act()]
        in_dim = width
    return nn.Sequential(*layers)


def masked_mean(x: torch.Tensor, mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Mean of ``x`` over axis ``dim``, counting only the entries where ``mask`` is True.

    Masked entries are replaced by exact zeros (``torch.where``, not a multiplication, so that even
    inf/NaN in masked entries cannot leak through), and the sum is divided by ``max(count, 1)``: a
    fully masked reduction gives zeros instead of 0/0 = NaN.

    :param x: float tensor.
    :param mask: bool tensor broadcastable to ``x``, with the same size as ``x`` along ``dim``.
    :param dim: the axis to reduce.
    :return: ``x`` reduced over ``dim`` (that axis removed).
    """
    mask = mask.expand_as(x)
    total = torch.where(mask, x, torch.zeros((), dtype=x.dtype, device=x.device)).sum(dim)
    count = mask.sum(dim).clamp(min=1).to(x.dtype)
    return total / count
