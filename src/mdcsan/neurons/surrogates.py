"""The spike function and its surrogate gradients (docs/design.md, 'Surrogate gradients').

Forward, every surrogate fires ``O = 1[V > V_th]``; backward, ``dO/dV = g(V - V_th)`` with ``g``
one of :data:`SURROGATES`, each with one width parameter:

- ``rect``: the paper's rectangular pseudo-gradient (Eq. 9), ``g(x) = 1[|x| < w]``, w = 0.5;
- ``sigmoid``: the derivative of ``sigmoid(alpha x)``, ``g(x) = alpha s (1 - s)``,
  ``s = sigmoid(alpha x)``, alpha = 4 (SpikingJelly's ``surrogate.Sigmoid``);
- ``atan``: the derivative of ``arctan(pi alpha x / 2) / pi + 1/2``,
  ``g(x) = (alpha / 2) / (1 + (pi alpha x / 2)^2)``, alpha = 2 (Fang et al., ICCV 2021;
  SpikingJelly's ``surrogate.ATan``).

Each integrates to 1 over x (the step it stands for rises by 1) and peaks at 1 at its default.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor


@dataclass(frozen=True)
class Surrogate(abc.ABC):
    """A surrogate gradient of the spike function: ``name`` (a key of :data:`SURROGATES`) and its
    width parameter ``width`` (rect's window w, sigmoid's and atan's slope alpha)."""

    width: float
    name: ClassVar[str] = ""
    #: The width a surrogate takes when none is given.
    default_width: ClassVar[float] = 0.0
    #: What the width is, for help texts.
    width_help: ClassVar[str] = ""

    @abc.abstractmethod
    def grad(self, x: Tensor) -> Tensor:
        """``dO/dV`` at ``x = V - V_th`` (any shape, ``x``'s dtype)."""

    def spike(self, v: Tensor, threshold: float, gradient: bool = True) -> Tensor:
        """Spikes ``O = (v > threshold)`` as floats, whose gradient is :meth:`grad` of
        ``v - threshold``.

        Written as ``H(v - th) + g(v - th) * (v - sg(v))``, with ``sg`` stop-gradient: the second
        term is exactly zero in the forward pass and carries ``g`` backward. Plain tensor
        operations, so TorchInductor can fuse it into the neuron chain. ``gradient=False`` drops
        the second term (the same spikes, no gradient): for the neuron chains whose backward
        pass is derived by hand."""
        o = (v > threshold).to(v.dtype)
        if not gradient:
            return o
        return o + self.grad(v - threshold) * (v - v.detach())


@dataclass(frozen=True)
class Rect(Surrogate):
    """The paper's rectangular pseudo-gradient (Eq. 9): 1 inside ``|V - V_th| < w``, else 0."""

    name: ClassVar[str] = "rect"
    default_width: ClassVar[float] = 0.5
    width_help: ClassVar[str] = "the window w"

    def grad(self, x: Tensor) -> Tensor:
        return (x.abs() < self.width).to(x.dtype)


@dataclass(frozen=True)
class Sigmoid(Surrogate):
    """``alpha s (1 - s)`` with ``s = sigmoid(alpha (V - V_th))``."""

    name: ClassVar[str] = "sigmoid"
    default_width: ClassVar[float] = 4.0
    width_help: ClassVar[str] = "the slope alpha"

    def grad(self, x: Tensor) -> Tensor:
        s = torch.sigmoid(self.width * x)
        return self.width * s * (1.0 - s)


@dataclass(frozen=True)
class ATan(Surrogate):
    """``(alpha / 2) / (1 + (pi alpha (V - V_th) / 2)^2)``."""

    name: ClassVar[str] = "atan"
    default_width: ClassVar[float] = 2.0
    width_help: ClassVar[str] = "the slope alpha"

    def grad(self, x: Tensor) -> Tensor:
        a = 0.5 * self.width
        ax = math.pi * a * x
        return a / (1.0 + ax * ax)


#: The paper's surrogate, the rectangular pseudo-gradient with window 0.5 (Eq. 9): every neuron's default.
RECT = Rect(Rect.default_width)
#: The surrogate gradients by name, the paper's first.
SURROGATES: dict[str, type[Surrogate]] = {s.name: s for s in (Rect, Sigmoid, ATan)}


def make_surrogate(name: str = "rect", width: float | None = None) -> Surrogate:
    """The surrogate ``name`` of :data:`SURROGATES` with ``width`` (its default when ``None``).

    Raises:
        ValueError: an unknown name, or a width that is not a positive number.
    """
    if name not in SURROGATES:
        raise ValueError(f"unknown surrogate {name!r}; allowed: {', '.join(SURROGATES)}")
    cls = SURROGATES[name]
    value = cls.default_width if width is None else float(width)
    if not value > 0:
        raise ValueError(f"the {name} surrogate's width ({cls.width_help}) must be positive, got {value}")
    return cls(value)


def spike(v: Tensor, threshold: float = 0.5, window: float = 0.5, surrogate: bool = True) -> Tensor:
    """Spikes ``O = (v > threshold)`` with the paper's rectangular pseudo-gradient (Eq. 9),
    ``dO/dV = 1 if |v - threshold| < window else 0``: :meth:`Surrogate.spike` of :class:`Rect`
    (``surrogate=False``: no gradient term)."""
    return Rect(window).spike(v, threshold, surrogate)
