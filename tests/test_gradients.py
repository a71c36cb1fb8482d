"""Gradients through the whole simulation (static solve + integrator) against central
finite differences, and under jit / vmap against the plain call."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _scenarios import run

import jaxtrack as jt
from jaxtrack import metrics

TRACK, VEHICLE = jt.Track(), jt.Vehicle()
# amplitude (m), wavelength (m), centre (m), subgrade modulus (Pa/m), speed (m/s)
P0 = np.array([0.010, 10.0, 70.0, 1.9e8, 300 / 3.6])
NAMES = ("amplitude", "wavelength", "centre", "subgrade_modulus", "speed")
# a shortened run: the leading wheelset from x = 60 m to 70 m, into the settled section
SHORT = dict(x0=60.0, duration=0.12)
SMOOTH = jt.SmoothContact(1e-6)


def outputs(p, contact=SMOOTH, **kw):
    track = dataclasses.replace(TRACK, subgrade_modulus=p[3])
    r = run(track, VEHICLE, jt.CosineSettlement(p[0], p[1], p[2]), speed=p[4],
                    contact=contact, **{**SHORT, **kw})
    return jnp.stack([metrics.peak_wheel_force(r, smooth=True), metrics.rms_carbody_acc(r),
                      metrics.unloading_rate(r, smooth=True)])


@pytest.fixture(scope="module")
def jacobian():
    return np.asarray(jax.jacfwd(outputs)(jnp.asarray(P0)))


@pytest.mark.slow
def test_forward_and_reverse_mode_agree(jacobian):
    reverse = np.stack([np.asarray(jax.grad(lambda p, i=i: outputs(p)[i])(jnp.asarray(P0)))
                        for i in range(3)])
    np.testing.assert_allclose(reverse, jacobian, rtol=1e-7, atol=1e-12 * np.abs(jacobian).max())


@pytest.mark.parametrize("i", range(5), ids=NAMES)
def test_gradient_matches_central_differences(jacobian, i):
    """Step 1e-6 x value (7e-5 m for the centre); tolerance 2e-4 relative.

    Measured: the difference quotient converges to the derivative as the step
    shrinks (1e-3, 1e-4, 1e-5, 1e-6: errors ~1e-2 ... 1e-6; a contact state that
    turns within the step gives the larger ones), to <= 5e-5 at 1e-6.
    """
    h = 1e-6 * P0[i]
    e = np.zeros(5)
    e[i] = h
    fd = (np.asarray(outputs(P0 + e)) - np.asarray(outputs(P0 - e))) / (2 * h)
    np.testing.assert_allclose(jacobian[:, i], fd, rtol=2e-4, err_msg=NAMES[i])
    assert np.all(jacobian[:, i] != 0), NAMES[i]


@pytest.mark.slow
def test_grad_under_jit_and_vmap_equals_plain():
    def peak(a):
        return outputs(jnp.asarray(P0).at[0].set(a))[0]

    amps = jnp.array([0.006, 0.010])
    plain = np.array([float(jax.grad(peak)(a)) for a in amps])
    jitted = np.array([float(jax.jit(jax.grad(peak))(a)) for a in amps])
    vmapped = np.asarray(jax.vmap(jax.grad(peak))(amps))
    np.testing.assert_allclose(jitted, plain, rtol=1e-9)
    np.testing.assert_allclose(vmapped, plain, rtol=1e-9)


@pytest.mark.slow
def test_gradients_finite_through_contact_switches():
    """No NaN or inf where contacts switch.

    Wheel-rail: 30 mm / 8 m applied to the rail (perfect contact) at 350 km/h
    unloads a wheel to zero, so Hertz is evaluated at delta <= 0. Subgrade: the
    default case with the exact step law, where the arched track lifts off and
    lands again under the wheels."""
    p = jnp.asarray(P0).at[0].set(0.030).at[1].set(8.0).at[4].set(350 / 3.6)
    r = run(TRACK, VEHICLE, jt.CosineSettlement(p[0], p[1], p[2]), speed=p[4],
                    perfect_contact=True, **SHORT)
    assert float(jnp.min(r.wheel_force)) == 0.0, "the case must include loss of wheel contact"
    g = np.asarray(jax.jacrev(lambda q: outputs(q, perfect_contact=True))(p))
    assert np.all(np.isfinite(g)) and np.any(g != 0)
    g = np.asarray(jax.jacrev(lambda q: outputs(q, jt.ExactContact()))(jnp.asarray(P0)))
    assert np.all(np.isfinite(g)) and np.any(g != 0)


def test_smooth_contact_tends_to_exact_in_the_dynamics():
    """Measured (largest relative error of the three outputs): 4e-2, 3e-3, 3e-5, 7e-5, 1e-5
    at widths 1e-4 ... 1e-8 m. Below 1 um the difference stops shrinking steadily at a floor
    of ~1e-4 (~1 N of wheel force, ~1e-5 of unloading rate), the exact step law's own
    error: it switches the subgrade stiffness inside a time step."""
    exact = np.asarray(outputs(jnp.asarray(P0), jt.ExactContact()))
    errors = [np.abs(np.asarray(outputs(jnp.asarray(P0), jt.SmoothContact(w))) / exact - 1).max()
              for w in (1e-4, 1e-5, 1e-6, 1e-7)]
    assert errors[0] > errors[1] > 10 * errors[2]
    assert max(errors[2:]) < 1e-4


@pytest.mark.slow
def test_smooth_maxima_bound_the_exact_ones():
    r = run(TRACK, VEHICLE, jt.CosineSettlement(*P0[:3]), **SHORT)
    for exact, smooth, scale, n in (
        (metrics.peak_wheel_force(r), metrics.peak_wheel_force(r, smooth=True), metrics.FORCE_SCALE, r.wheel_force.size),
        (metrics.peak_carbody_acc(r), metrics.peak_carbody_acc(r, smooth=True), metrics.ACC_SCALE, 2 * r.carbody_acc.size),
        (metrics.unloading_rate(r), metrics.unloading_rate(r, smooth=True), metrics.RATE_SCALE, r.wheel_force.size),
    ):
        assert float(exact) <= float(smooth) <= float(exact) + scale * np.log(n)
    st = jt.solve_static(TRACK, jt.CosineSettlement(*P0[:3]))
    free = float(np.sum(np.asarray(st.contact) == 0)) * TRACK.grid_spacing
    assert float(metrics.unsupported_length(st, width=1e-9)) == pytest.approx(free, abs=TRACK.grid_spacing)


TRACK_LEAVES = ("fastener_stiffness", "mortar_E", "subgrade_damping", "slab_E", "base_E")


@pytest.mark.slow
def test_gradient_with_respect_to_track_leaves():
    """k1, k2 (via the mortar modulus), c3, slab and base EI (via E): jacfwd vs central
    differences on a 0.05 s run over the section. Step 1e-4 x value: the peak barely
    moves with the mortar modulus (1.6e-8 N/Pa), so a smaller step drowns in round-off;
    tolerance 1e-3."""
    base = np.array([float(getattr(TRACK, n)) for n in TRACK_LEAVES])
    s = jt.CosineSettlement(*P0[:3])

    def peak(v):
        track = dataclasses.replace(TRACK, **dict(zip(TRACK_LEAVES, v)))
        r = run(track, VEHICLE, s, contact=SMOOTH, x0=66.0, duration=0.05)
        return metrics.peak_wheel_force(r, smooth=True)

    J = np.asarray(jax.jacfwd(peak)(jnp.asarray(base)))
    for i, name in enumerate(TRACK_LEAVES):
        e = np.zeros(len(base))
        e[i] = 1e-4 * base[i]
        fd = (float(peak(base + e)) - float(peak(base - e))) / (2 * e[i])
        assert J[i] == pytest.approx(fd, rel=1e-3), name


@pytest.mark.slow
def test_gradient_with_respect_to_free_form_nodes():
    """A nodal settlement profile: one reverse pass gives every node's sensitivity."""
    def peak(values):
        s = jt.FreeFormSettlement(values, start=64.0, stop=76.0)
        r = run(TRACK, VEHICLE, s, contact=SMOOTH, x0=60.0, duration=0.1)
        return metrics.peak_wheel_force(r, smooth=True)

    v0 = 0.008 * np.sin(np.pi * np.arange(1, 12) / 12)
    g = np.asarray(jax.grad(peak)(jnp.asarray(v0)))
    assert np.all(np.isfinite(g)) and np.count_nonzero(g) >= 8
    k = int(np.argmax(np.abs(g)))
    e = np.zeros_like(v0)
    e[k] = 1e-8
    fd = (float(peak(v0 + e)) - float(peak(v0 - e))) / 2e-8
    assert g[k] == pytest.approx(fd, rel=1e-3)
