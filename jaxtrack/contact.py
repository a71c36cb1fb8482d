"""Tensionless springs: their contact laws (paper Eqs. 7, 12) and the static stage's
system condensed onto them (``StaticOperators``, what a track family hands the contact
iteration).

A law maps the compression ``g = Z_b - Z_0`` (m, positive when the base presses
into the settled subgrade) to the spring's engagement. Each law also gives its
linearisation ``s(g) ~ H g + r`` about a state, which is what the static fixed
point and its implicit derivative use:

* ``ExactContact``: the paper's step function, ``s(g) = max(g, 0)``.
* ``SmoothContact(width)``: ``s(g) = width * softplus(g / width)``, smooth and
  never negative (still tensionless); it tends to ``ExactContact`` as the width
  goes to 0 with an error of at most ``width * ln 2`` in ``s``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._pytree import check_positive, pytree_dataclass
from ._types import ArrayLike

__all__ = ["Bilateral", "BilateralShare", "ContactLaw", "ExactContact", "SmoothContact",
           "DEFAULT_SMOOTH_WIDTH", "StaticOperators", "contact_law"]

# 1 um: 60x smaller than the 0.06 mm far-field subgrade compression under the
# track's weight, so the smooth law's force at zero gap (k3 * width * ln 2 =
# 62 N per spring) is ~1 % of the far-field spring force.
DEFAULT_SMOOTH_WIDTH = 1.0e-6


@pytree_dataclass
class ExactContact:
    """Step-function contact: engaged when compressed, free otherwise."""

    def engagement(self, g: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return jnp.where(g > 0, 1.0, 0.0).astype(jnp.result_type(g))

    def compression(self, g: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return jnp.maximum(g, 0.0)

    def linearise(
        self, g: Float[ArrayLike, "*shape"]
    ) -> tuple[Float[Array, "*shape"], Float[Array, "*shape"]]:
        return self.engagement(g), jnp.zeros_like(g)


@pytree_dataclass
class SmoothContact:
    """Softplus contact of the given ``width`` (m)."""

    width: float = DEFAULT_SMOOTH_WIDTH
    """m, the softplus width: ``s(g) = width * softplus(g / width)``."""

    def __post_init__(self):
        check_positive("SmoothContact.width", self.width, "m")

    def engagement(self, g: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return jax.nn.sigmoid(g / self.width)

    def compression(self, g: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return self.width * jax.nn.softplus(g / self.width)

    def linearise(
        self, g: Float[ArrayLike, "*shape"]
    ) -> tuple[Float[Array, "*shape"], Float[Array, "*shape"]]:
        h = self.engagement(g)
        return h, self.compression(g) - h * g


def contact_law(name: str, width: float = DEFAULT_SMOOTH_WIDTH) -> ExactContact | SmoothContact:
    """``"exact"`` or ``"smooth"`` (the CLI's ``--contact``) as a law."""
    if name == "exact":
        return ExactContact()
    if name == "smooth":
        return SmoothContact(width)
    raise ValueError(f"contact must be 'exact' or 'smooth'; got {name!r}")


@pytree_dataclass
class BilateralShare:
    """``law`` with a share ``bilateral`` of perfect contact: 0 is ``law``, 1 is
    ``Bilateral``, both exactly (``(1 - t) law + t bilateral``, with t a leaf).

    One pytree type for a run and its perfect-contact comparison
    (``Scenario.with_perfect_contact``), so that both are one compiled program.
    """

    law: ExactContact | SmoothContact
    bilateral: float

    def engagement(self, g: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        t = self.bilateral
        return (1.0 - t) * self.law.engagement(g) + t

    def compression(self, g: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        t = self.bilateral
        return (1.0 - t) * self.law.compression(g) + t * g

    def linearise(
        self, g: Float[ArrayLike, "*shape"]
    ) -> tuple[Float[Array, "*shape"], Float[Array, "*shape"]]:
        t = self.bilateral
        h, r = self.law.linearise(g)
        return (1.0 - t) * h + t, (1.0 - t) * r


@pytree_dataclass
class Bilateral:
    """Perfect contact: a linear spring that also pulls (the paper's comparison case)."""

    def engagement(self, g: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return jnp.ones_like(g)

    def compression(self, g: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return g

    def linearise(
        self, g: Float[ArrayLike, "*shape"]
    ) -> tuple[Float[Array, "*shape"], Float[Array, "*shape"]]:
        return jnp.ones_like(g), jnp.zeros_like(g)


# a subgrade contact law: ``ExactContact`` or ``SmoothContact``, or one of the
# perfect-contact comparison's (``Scenario.perfect_contact``, ``with_perfect_contact``)
ContactLaw = ExactContact | SmoothContact | Bilateral | BilateralShare


class StaticOperators(NamedTuple):
    """A family's static stage condensed onto its tensionless springs: with ``u`` (Mc,)
    each spring's compression coordinate and ``d`` its offset (``contact_offsets``), the
    springs' forces ``k (H (u - d) + r)`` (the contact law linearised about the
    current state, ``H`` its engagement) close ``(S0 + W diag(k H)) u = c0 + W diag(k) (H d - r)``.

    ``W`` (Mc, Mc) is the springs' flexibility (how a unit force in spring j moves
    ``u_i``), ``stiffness`` (N/m) each spring's or one for all, ``back(u)`` the layers
    above them. CRTS I: the subgrade springs at the base nodes, ``u`` the base's
    deflection there, ``d`` the settled subgrade.
    """

    S0: jnp.ndarray
    c0: jnp.ndarray
    W: jnp.ndarray
    stiffness: jnp.ndarray
    back: object
