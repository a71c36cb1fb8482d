"""Beam influence functions of the flexibility method (paper Eqs. 2-4).

Deflections are positive downward for downward loads. ``x`` and ``xi`` are
measured from the beam's left support.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = [
    "simply_supported_point",
    "simply_supported_uniform",
    "simply_supported_end_moments",
    "chord_flexibility",
]


def simply_supported_point(x, xi, length, EI):
    """Deflection at ``x`` due to a unit load at ``xi`` (Eq. 2, both branches).

    Written with ``min``/``max`` of the two positions, which is Eq. 2 with
    Maxwell's reciprocity made explicit.
    """
    a = jnp.minimum(x, xi)
    b = length - jnp.maximum(x, xi)
    return a * b * (length**2 - a**2 - b**2) / (6.0 * EI * length)


def simply_supported_uniform(x, length, EI):
    """Deflection at ``x`` due to a unit uniform load over the span (Eq. 2, u_i)."""
    return x * (length**3 - 2.0 * length * x**2 + x**3) / (24.0 * EI)


def simply_supported_end_moments(x, length, EI):
    """Deflection at ``x`` due to unit hogging moments at both supports (upward: negative)."""
    return -x * (length - x) / (2.0 * EI)


def chord_flexibility(x, EI, total_length):
    """Free-free beam as simply supported on its end nodes plus rigid motion (Eqs. 3-4).

    ``x`` (n,) are the node positions; the first and last are the chord ends
    where the beam is notionally supported, and the beam overhangs them
    symmetrically up to ``total_length``. Returns ``(W, u)``: the deflection
    relative to the chord through the end nodes is ``W @ f + u * q`` for nodal
    loads ``f`` and a uniform load ``q`` over the whole length, overhangs
    included (their weight hogs the span). Rigid motion is added separately.
    """
    x = jnp.asarray(x)
    s = x - x[0]
    span = x[-1] - x[0]
    overhang = 0.5 * (total_length - span)
    W = simply_supported_point(s[:, None], s[None, :], span, EI)
    u = simply_supported_uniform(s, span, EI) + 0.5 * overhang**2 * simply_supported_end_moments(
        s, span, EI
    )
    return W, u
