"""Mode shapes against the beam equation, the vehicle against statics, Hertz, the PSD."""

import jax
import jax.numpy as jnp
import jax.test_util
import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.irregularity import chinese_hsr_psd
from jaxtrack.modal import MirroredSines, _sin_multiples, free_free_roots, free_free_shapes
from jaxtrack.vehicle import vehicle_accelerations, vehicle_static_state


def test_free_free_roots():
    """cos(b) cosh(b) = 1: 4.7300, 7.8532, 10.9956, then (k + 1/2) pi."""
    b = free_free_roots(8)
    np.testing.assert_allclose(b[:3], [4.730040745, 7.853204624, 10.995607838], rtol=1e-9)
    np.testing.assert_allclose(np.cos(b) - 1.0 / np.cosh(b), 0.0, atol=1e-13)
    np.testing.assert_allclose(b[5:], (np.arange(6, 9) + 0.5) * np.pi, rtol=1e-6)


@pytest.mark.parametrize("k", [0, 3, 7])
def test_free_free_shapes_solve_the_beam_equation(k):
    """X'''' = beta^4 X inside, X'' = X''' = 0 at both free ends (finite differences)."""
    l = 4.95
    b = free_free_roots(8)[k] / l
    h = 5e-3
    xi = np.linspace(0.5, l - 0.5, 9)
    X = lambda x: free_free_shapes(np.asarray(x), l, 8)[..., 2 + k]  # noqa: E731
    d4 = (X(xi + 2 * h) - 4 * X(xi + h) + 6 * X(xi) - 4 * X(xi - h) + X(xi - 2 * h)) / h**4
    np.testing.assert_allclose(d4, b**4 * X(xi), atol=1e-3 * b**4 * 2)  # |X| <= 2
    for end in (0.0, l):
        s = 1.0 if end == 0.0 else -1.0
        e = np.array([end, end + s * h, end + 2 * s * h, end + 3 * s * h])
        v = X(e)
        d2 = (2 * v[0] - 5 * v[1] + 4 * v[2] - v[3]) / h**2
        assert abs(d2) < 1e-3 * b**2 * 2


def test_free_free_shapes_orthonormal():
    l = 4.95
    xi = np.linspace(0, l, 40001)
    X = free_free_shapes(xi, l, 10)
    w = np.full(xi.size, xi[1] - xi[0])
    w[[0, -1]] /= 2
    np.testing.assert_allclose((X * w[:, None]).T @ X / l, np.eye(12), atol=1e-6)


def _symmetric_points(rng, count, length):
    half = np.sort(rng.uniform(0.0, 0.5 * length, count // 2))
    return np.concatenate([half, [0.5 * length] * (count % 2), length - half[::-1]])


@pytest.mark.parametrize("count,n", [(240, 240), (479, 120), (7, 5), (8, 3), (5, 6)])
def test_mirrored_sines_are_the_sine_products(count, n):
    """Both products in halves equal the dense ones built from sin() directly, for even
    and odd point and mode counts."""
    rng = np.random.default_rng(count + n)
    length = 150.0
    s = _symmetric_points(rng, count, length)
    sines = MirroredSines.at(s, length, n)
    direct = np.sqrt(2.0) * np.sin(np.pi * np.arange(1, n + 1)[:, None] * s[None, :] / length)
    np.testing.assert_allclose(sines.dense(), direct, rtol=0, atol=1e-12)
    q, f = rng.standard_normal((3, n)), rng.standard_normal((2, count))
    halves = jnp.asarray(sines.halves)
    np.testing.assert_allclose(sines.synthesise(halves, q), q @ direct, rtol=0, atol=1e-11)
    np.testing.assert_allclose(sines.project(halves, f), f @ direct.T, rtol=0, atol=1e-11)
    # under jit and vmap as in the plain call
    np.testing.assert_allclose(jax.jit(jax.vmap(sines.synthesise, (None, 0)))(halves, q),
                               sines.synthesise(halves, q), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(jax.jit(jax.vmap(sines.project, (None, 0)))(halves, f),
                               sines.project(halves, f), rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("rows", [(), (2,), (3, 2)], ids=["vector", "2 rows", "3x2 rows"])
def test_mirrored_sines_derivatives_are_the_dense_products(rows):
    """The synthesis has its own JVP (a row at a time, for reverse mode's sake): forward
    and reverse mode, in the amplitudes and in the (scaled) matrix, equal the dense
    product's, which is linear in each; and central differences agree. 3 x 2 rows are
    more than ``modal._ROWS_APART``: the tangent is the one product there."""
    rng = np.random.default_rng(7)
    length, count, n = 150.0, 9, 7
    s = _symmetric_points(rng, count, length)
    sines = MirroredSines.at(s, length, n)
    direct = jnp.asarray(sines.dense())
    q, dq = (jnp.asarray(rng.standard_normal(rows + (n,))) for _ in range(2))

    def ours(scale, q):
        return sines.synthesise(scale * jnp.asarray(sines.halves), q)

    def dense(scale, q):
        return q @ (scale * direct)

    args, tangents = (1.3, q), (0.4, dq)
    for f in (ours, dense):
        assert f(*args).shape == rows + (count,)
    out, d_out = jax.jvp(ours, args, tangents)
    ref, d_ref = jax.jvp(dense, args, tangents)
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d_out, d_ref, rtol=0, atol=1e-12)
    ct = jnp.asarray(rng.standard_normal(rows + (count,)))
    for got, want in zip(jax.vjp(ours, *args)[1](ct), jax.vjp(dense, *args)[1](ct)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-11)
    jax.test_util.check_grads(ours, args, order=2, modes=("fwd", "rev"), eps=1e-4)


def test_mirrored_sines_refuse_asymmetric_points():
    with pytest.raises(ValueError, match="symmetric about mid-span"):
        MirroredSines.at(np.array([1.0, 2.0, 7.0]), 10.0, 4)


@pytest.mark.parametrize("n", [1, 2, 3, 16, 17, 240])
def test_sin_multiples_are_the_sines(n):
    theta = np.linspace(-3.0, 3.0, 41)
    direct = np.sin(np.arange(1, n + 1) * theta[:, None])
    # a few ulp of the largest angle, n |theta|
    np.testing.assert_allclose(_sin_multiples(theta, n), direct, rtol=0,
                               atol=8 * np.finfo(float).eps * 3.0 * n)
    grad = jax.grad(lambda t: _sin_multiples(t, n).sum())(0.7)
    np.testing.assert_allclose(grad, np.sum(np.arange(1, n + 1) * np.cos(0.7 * np.arange(1, n + 1))),
                               rtol=1e-12, atol=1e-12)


def test_vehicle_at_rest_on_rigid_track():
    """Static wheel load 66.2 kN; standing still, every acceleration is zero, level or not."""
    v = jt.Vehicle()
    p0 = v.static_wheel_load
    assert float(p0) == pytest.approx(66.2e3, rel=2e-3)
    for seats in (jnp.zeros(4), jnp.array([1e-3, -2e-3, 0.5e-3, 3e-3])):
        z = vehicle_static_state(v, seats)
        acc = vehicle_accelerations(v, z, jnp.zeros(10), jnp.full(4, p0))
        np.testing.assert_allclose(np.asarray(acc), 0.0, atol=1e-12)


def test_hertz():
    h = jt.Hertz.worn(0.43)
    assert float(h.G) == pytest.approx(3.86e-8 * 0.43**-0.115)
    assert float(jt.Hertz.conical(0.43).G) == pytest.approx(4.57e-8 * 0.43**-0.149)
    p0 = 66.2e3
    assert float(h.force(h.compression(p0))) == pytest.approx(p0, rel=1e-12)
    for d in (-1e-4, 0.0, 1e-12):
        g = float(jax.grad(h.force)(d))
        assert np.isfinite(g) and g >= 0
    assert float(h.force(-1e-5)) == 0.0
    d0 = float(h.compression(p0))
    fd = (float(h.force(d0 * 1.0001)) - float(h.force(d0 * 0.9999))) / (2e-4 * d0)
    assert float(h.stiffness(p0)) == pytest.approx(fd, rel=1e-6)


def test_irregularity_variance_matches_psd():
    """The ensemble mean square equals the PSD integrated over 2-200 m wavelengths.

    The power sits in the longest wavelengths, so one 150 m sample says little;
    over 512 samples the estimate's scatter is a few per cent (tolerance 10 %).
    """
    f = np.linspace(1 / 200, 1 / 2, 200001)
    expected = np.trapezoid(chinese_hsr_psd(f), f) * 1e-6  # mm^2 -> m^2
    keys = jax.random.split(jax.random.PRNGKey(0), 512)
    samples = jax.vmap(lambda k: jt.sample_irregularity(k, 0.0, 150.0, dx=0.5).values)(keys)
    ms = float(jnp.mean(samples**2))
    assert ms == pytest.approx(expected, rel=0.1)
    assert 0.1e-3 < np.sqrt(ms) < 5e-3  # a ballastless-track profile: about a millimetre
