"""Hertz wheel-rail contact (paper Eqs. 15-16)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._pytree import check_positive, pytree_dataclass
from ._types import ArrayLike, RealScalarLike

__all__ = ["Hertz"]


@pytree_dataclass
class Hertz:
    """p = (delta / G)^1.5 for compression delta > 0, else 0 (loss of contact).

    ``G`` in m/N^(2/3). Zhai's formulas for a wheel of radius R (m):
    worn tread G = 3.86 R^-0.115 1e-8 (default), conical G = 4.57 R^-0.149 1e-8.
    """

    G: float
    """m/N^(2/3), the contact constant: compression delta = G p^(2/3) under wheel load p (N)."""

    def __post_init__(self):
        check_positive("Hertz.G", self.G, "m/N^(2/3)")

    @classmethod
    def worn(cls, radius: RealScalarLike = 0.43) -> Hertz:
        return cls(3.86e-8 * radius**-0.115)

    @classmethod
    def conical(cls, radius: RealScalarLike = 0.43) -> Hertz:
        return cls(4.57e-8 * radius**-0.149)

    def force(self, delta: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        # double where: the power's derivative is evaluated only on compressed
        # contacts, so the gradient is exactly 0 (not NaN) at and beyond separation
        on = delta > 0
        d = jnp.where(on, delta, 1.0)
        return jnp.where(on, (d / self.G) ** 1.5, 0.0)

    def compression(self, force: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """Static compression (m) under a wheel load (N)."""
        return self.G * force ** (2.0 / 3.0)

    def stiffness(self, force: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """dp/d(delta) at a wheel load (N), N/m."""
        return 1.5 * force ** (1.0 / 3.0) / self.G
