"""Subgrade settlement profiles Z_0(x) (m, positive downward).

Each profile is a pytree whose parameters are leaves, so a profile can be
differentiated, vmapped over and jitted. ``AbstractSettlement`` is the
interface a new profile fills in: ``__call__(x)`` (m, z down), ``section``
(the settled region (lo, hi) m, None for "everywhere", checked to lie on the
track) and ``shortest`` (m, its shortest feature, which a record must be long
enough to resolve).
"""

from __future__ import annotations

import abc
import functools
import math

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._pytree import (
    check_finite,
    check_positive,
    check_range,
    concrete_value,
    pytree_dataclass,
    static,
)
from ._types import ArrayLike

__all__ = [
    "AbstractSettlement",
    "CosineSettlement",
    "SettlementSum",
    "FreeFormSettlement",
    "UniformSettlement",
    "MirroredSettlement",
    "as_settlement",
    "check_on_track",
]


class AbstractSettlement(abc.ABC):
    """A settlement profile Z_0(x): see the module docstring."""

    @abc.abstractmethod
    def __call__(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]: ...

    @property
    @abc.abstractmethod
    def section(self): ...

    @property
    @abc.abstractmethod
    def shortest(self) -> float: ...


@pytree_dataclass
class CosineSettlement(AbstractSettlement):
    """Paper Eq. 19: ``A/2 (1 - cos(2 pi (x - x_s) / s))`` over one wavelength, 0 elsewhere.

    ``centre`` is the middle of the section ``[centre - s/2, centre + s/2]``;
    the profile and its slope are continuous at the section ends, so it is
    differentiable in all three parameters.
    """

    amplitude: float = 0.010
    """m, the deepest settlement, at the centre."""
    wavelength: float = 10.0
    """m, the settlement section's length (the cosine's wavelength)."""
    centre: float = 70.0
    """m, the section's centre along the track."""

    def __post_init__(self):
        check_range("CosineSettlement.amplitude", self.amplitude, 0.0, unit="m")
        check_positive("CosineSettlement.wavelength", self.wavelength, "m")
        check_finite("CosineSettlement.centre", self.centre, "m")

    def __call__(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        u = (x - self.centre) / self.wavelength
        inside = jnp.abs(u) < 0.5
        # where() on the argument too, so the gradient outside the section is 0, not NaN*0
        u_in = jnp.where(inside, u, 0.0)
        return jnp.where(inside, 0.5 * self.amplitude * (1.0 + jnp.cos(2.0 * jnp.pi * u_in)), 0.0)

    @property
    def section(self):
        return (self.centre - 0.5 * self.wavelength, self.centre + 0.5 * self.wavelength)

    @property
    def shortest(self):
        return self.wavelength


@pytree_dataclass
class SettlementSum(AbstractSettlement):
    """The sum of several profiles."""

    parts: tuple[AbstractSettlement, ...]
    """The settlement profiles summed."""

    def __call__(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return sum(p(x) for p in self.parts)

    @property
    def section(self):
        ends = [p.section for p in self.parts]
        # jnp, not min/max: under jit the ends are tracers
        return (functools.reduce(jnp.minimum, (e[0] for e in ends)),
                functools.reduce(jnp.maximum, (e[1] for e in ends)))

    @property
    def centre(self):
        lo, hi = self.section
        return 0.5 * (lo + hi)

    @property
    def shortest(self):
        return functools.reduce(jnp.minimum, (p.shortest for p in self.parts))


@pytree_dataclass
class FreeFormSettlement(AbstractSettlement):
    """Piecewise-linear settlement over the window ``[start, stop]``.

    ``values`` (m) are taken at ``len(values)`` equally spaced interior nodes;
    the profile is zero at and beyond the window ends, so it is continuous.
    """

    values: jnp.ndarray
    """m, the settlement at ``len(values)`` equally spaced interior nodes of the window."""
    start: float = static(60.0)
    """m, the window's start (the profile is zero at and before it)."""
    stop: float = static(80.0)
    """m, the window's end (the profile is zero at and beyond it)."""

    def __post_init__(self):
        check_finite("FreeFormSettlement.values", self.values, "m")
        if self.stop <= self.start:
            raise ValueError(
                f"FreeFormSettlement window must have stop > start; got [{self.start}, {self.stop}] m"
            )
        arr = concrete_value(self.values)
        if arr is not None and arr.ndim != 1:
            raise ValueError(f"FreeFormSettlement.values must be 1-D; got shape {arr.shape}")

    @property
    def nodes(self):
        n = np.shape(self.values)[-1]
        return np.linspace(self.start, self.stop, n + 2)

    def __call__(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        v = jnp.concatenate([jnp.zeros(1), jnp.asarray(self.values), jnp.zeros(1)])
        return jnp.interp(x, jnp.asarray(self.nodes), v, left=0.0, right=0.0)

    @property
    def section(self):
        return (self.start, self.stop)

    @property
    def centre(self):
        return 0.5 * (self.start + self.stop)

    @property
    def shortest(self):
        """Two node spacings: the shortest dip the nodes can draw."""
        return 2.0 * (self.stop - self.start) / (np.shape(self.values)[-1] + 1)


@pytree_dataclass
class UniformSettlement(AbstractSettlement):
    """The same settlement everywhere, track ends included (a rigid lowering)."""

    depth: float = 0.0
    """m, z down."""

    def __post_init__(self):
        check_finite("UniformSettlement.depth", self.depth, "m")

    def __call__(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return jnp.full(jnp.shape(x), self.depth, dtype=jnp.result_type(self.depth, x))

    section = None
    shortest = math.inf


@pytree_dataclass
class MirroredSettlement(AbstractSettlement):
    """``inner`` read in the mirrored coordinate ``x = about - chainage``: the settlement as
    a train running towards decreasing chainage meets it, in the model's coordinate (where
    every train runs in +x)."""

    inner: AbstractSettlement
    """The settlement in the line's chainage."""
    about: float = 0.0
    """m: the model's ``x`` is ``about - chainage``."""

    def __call__(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return self.inner(self.about - jnp.asarray(x))

    @property
    def section(self):
        section = self.inner.section
        return None if section is None else (self.about - section[1], self.about - section[0])

    @property
    def shortest(self):
        return self.inner.shortest


def as_settlement(settlement):
    """``None`` means level subgrade: no settlement anywhere."""
    return UniformSettlement(0.0) if settlement is None else settlement


def check_on_track(settlement, track) -> None:
    """Raise unless the settled section lies inside the track, clear of its ends."""
    section = getattr(settlement, "section", None)
    if section is None:
        return
    lo, hi = (concrete_value(v) for v in section)
    if lo is None or hi is None:
        return
    if lo < track.x_start or hi > track.x_end:
        raise ValueError(
            f"settlement section [{float(lo):g}, {float(hi):g}] m must lie on the track, "
            f"within [{track.x_start:g}, {track.x_end:g}] m"
        )
