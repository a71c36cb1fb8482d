"""Beam influence functions against textbook closed forms (not against themselves)."""

import numpy as np
import pytest

from jaxtrack.influence import (
    chord_flexibility,
    simply_supported_end_moments,
    simply_supported_point,
    simply_supported_uniform,
)

L, EI, P, q = 7.3, 2.1e7, 1.0e4, 3.0e3


def test_point_load_midspan():
    assert float(simply_supported_point(L / 2, L / 2, L, EI)) * P == pytest.approx(
        P * L**3 / (48 * EI), rel=1e-13
    )


@pytest.mark.parametrize("a", [0.7, 2.9, 5.5])
def test_point_load_both_branches(a):
    """w(x) for a load at a: Pbx(L^2-b^2-x^2)/(6EIL) left of it, Pa(L-x)(2Lx-x^2-a^2)/(6EIL) right."""
    b = L - a
    x = np.linspace(0, L, 57)
    left = P * b * x * (L**2 - b**2 - x**2) / (6 * EI * L)
    right = P * a * (L - x) * (2 * L * x - x**2 - a**2) / (6 * EI * L)
    expected = np.where(x <= a, left, right)
    got = P * np.asarray(simply_supported_point(x, a, L, EI))
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-18)
    # Maxwell: the load and the observation point may be swapped
    np.testing.assert_allclose(P * np.asarray(simply_supported_point(a, x, L, EI)), expected, rtol=1e-12, atol=1e-18)


def test_uniform_load():
    assert float(simply_supported_uniform(L / 2, L, EI)) * q == pytest.approx(
        5 * q * L**4 / (384 * EI), rel=1e-13
    )
    x = np.linspace(0, L, 31)
    np.testing.assert_allclose(np.asarray(simply_supported_uniform(x[[0, -1]], L, EI)), 0.0, atol=1e-20)


def test_end_moments_midspan():
    """Equal hogging end moments M lift the midspan by M L^2 / (8 EI)."""
    M = 5.0e3
    assert float(simply_supported_end_moments(L / 2, L, EI)) * M == pytest.approx(
        -M * L**2 / (8 * EI), rel=1e-13
    )


def test_free_free_slab_balanced_on_its_centre():
    """A free-free beam under self-weight, held at its centre: each half is a cantilever.

    Relative to the centre, w(x) = q (x^4 - 4 c x^3 + 6 c^2 x^2) / (24 EI), c = half length,
    including the overhangs beyond the end nodes (here 0.2875 m each side).
    """
    total = 4.95
    x = np.linspace(-2.1875, 2.1875, 15)
    W, u = chord_flexibility(x, EI, total)
    f = np.zeros(15)
    f[7] = -q * total  # the central support pushes up with the whole weight
    z = np.asarray(W @ f + u * q)
    rel = z - z[7]
    r = np.abs(x)
    c = total / 2
    expected = q * (r**4 - 4 * c * r**3 + 6 * c**2 * r**2) / (24 * EI)
    np.testing.assert_allclose(rel, expected, rtol=1e-11, atol=1e-16)
