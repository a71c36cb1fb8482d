import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtrack as jt


def test_cosine_is_eq19():
    s = jt.CosineSettlement(0.010, 10.0, 70.0)
    x = np.linspace(60, 80, 401)
    x_s = 65.0  # section start
    inside = (x >= 65) & (x <= 75)
    expected = np.where(inside, 0.005 * (1 - np.cos(2 * np.pi * (x - x_s) / 10.0)), 0.0)
    np.testing.assert_allclose(np.asarray(s(x)), expected, atol=1e-15)
    assert float(s(70.0)) == pytest.approx(0.010)
    assert s.section == (65.0, 75.0)


def test_cosine_gradients_finite_everywhere():
    x = jnp.linspace(50, 90, 161)  # includes points outside and on the section ends
    g = jax.jacfwd(lambda p: jt.CosineSettlement(*p)(x))(jnp.array([0.01, 10.0, 70.0]))
    assert np.all(np.isfinite(np.asarray(g)))
    assert np.all(np.asarray(g)[np.abs(np.asarray(x) - 70) >= 5] == 0)
    assert np.all(np.asarray(g)[np.abs(np.asarray(x) - 70) < 4.9, 0] > 0)  # d/d amplitude


def test_sum_and_free_form():
    a = jt.CosineSettlement(0.004, 8.0, 64.0)
    b = jt.CosineSettlement(0.006, 6.0, 75.0)
    s = jt.SettlementSum((a, b))
    x = np.linspace(55, 85, 301)
    np.testing.assert_allclose(np.asarray(s(x)), np.asarray(a(x)) + np.asarray(b(x)))
    assert s.section == (60.0, 78.0)

    f = jt.FreeFormSettlement(jnp.array([0.002, 0.006, 0.003]), start=60.0, stop=80.0)
    np.testing.assert_allclose(np.asarray(f(np.array([55.0, 60.0, 65.0, 67.5, 70.0, 80.0, 90.0]))),
                               [0, 0, 0.002, 0.004, 0.006, 0, 0], atol=1e-15)
    g = jax.grad(lambda v: jt.FreeFormSettlement(v, 60.0, 80.0)(67.5))(jnp.array([0.002, 0.006, 0.003]))
    np.testing.assert_allclose(np.asarray(g), [0.5, 0.5, 0.0])


def test_profiles_vmap_and_jit():
    x = jnp.linspace(60, 80, 81)
    amps = jnp.array([0.005, 0.010, 0.020])
    batched = jax.vmap(lambda a: jt.CosineSettlement(a, 10.0, 70.0)(x))(amps)
    for a, row in zip(amps, batched):
        np.testing.assert_allclose(np.asarray(row), np.asarray(jax.jit(lambda a: jt.CosineSettlement(a, 10.0, 70.0)(x))(a)))
        np.testing.assert_allclose(np.asarray(row), np.asarray(jt.CosineSettlement(float(a), 10.0, 70.0)(x)))


def test_static_solve_takes_every_profile():
    track = jt.Track()
    for s in (jt.SettlementSum((jt.CosineSettlement(0.004, 8.0, 64.0), jt.CosineSettlement(0.006, 6.0, 75.0))),
              jt.FreeFormSettlement(jnp.array([0.002, 0.006, 0.003]), start=60.0, stop=80.0)):
        r = jt.solve_static(track, s)
        assert bool(r.converged)
        assert float(jnp.max(r.gap)) > 0


def test_profiles_fill_in_the_settlement_interface():
    """Every profile is an AbstractSettlement with a section and its shortest feature."""
    from jaxtrack.inference.profiles import AbstractProfile, CosineProfile, FreeProfile

    cos = jt.CosineSettlement(0.01, 8.0, 70.0)
    free = jt.FreeFormSettlement(jnp.zeros(9), start=60.0, stop=80.0)  # nodes 2 m apart
    both = jt.SettlementSum((cos, jt.CosineSettlement(0.005, 12.0, 90.0)))
    for profile, shortest in ((cos, 8.0), (free, 4.0), (both, 8.0),
                              (jt.UniformSettlement(0.0), float("inf"))):
        assert isinstance(profile, jt.settlement.AbstractSettlement)
        assert float(profile.shortest) == pytest.approx(shortest)
    assert both.section == (66.0, 96.0)
    # fit profiles: the shortest wavelength allowed, or two node spacings
    assert CosineProfile((20.0, 60.0)).shortest == 3.0
    free_fit = FreeProfile((20.0, 60.0), spacing=2.0)
    assert isinstance(free_fit, AbstractProfile) and free_fit.shortest == pytest.approx(4.0)
