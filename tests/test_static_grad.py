"""Gradients of the static solve (implicit, through the converged contact state)
against central finite differences, and jit / vmap against the plain call."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtrack as jt

TRACK = jt.Track()
P0 = np.array([0.010, 10.0, 1.9e8])  # amplitude (m), wavelength (m), subgrade modulus (Pa/m)
NAMES = ("amplitude", "wavelength", "subgrade_modulus")


def outputs(p, contact):
    """Rail deflection at the centre and the largest subgrade spring force."""
    track = dataclasses.replace(TRACK, subgrade_modulus=p[2])
    s = jt.CosineSettlement(p[0], p[1], 70.0)
    r = jt.solve_static(track, s, contact=contact)
    return jnp.stack([jt.rail_deflection_at(r, 70.0), jnp.max(r.subgrade_force)])


@pytest.mark.parametrize("contact", [pytest.param(jt.ExactContact(), marks=pytest.mark.slow),
                                     jt.SmoothContact(1e-6)], ids=["exact", "smooth"])
def test_gradients_match_finite_differences(contact):
    """Central differences with step 1e-5 x value; tolerance 2e-3 relative.

    The step is that small because a contact node may switch within a larger
    one (the exact law's derivative jumps there; the smooth law's turns over a
    width of 1 um); below it, round-off of the solve (~1e-8 |Z|) sets the
    floor. Measured agreement: <= 7e-4.
    """
    J = np.asarray(jax.jacfwd(outputs)(jnp.asarray(P0), contact))
    Jr = np.asarray(jax.jacrev(outputs)(jnp.asarray(P0), contact))
    np.testing.assert_allclose(Jr, J, rtol=1e-6, atol=1e-15)
    for i, name in enumerate(NAMES):
        h = 1e-5 * P0[i]
        e = np.zeros(3)
        e[i] = h
        fd = (np.asarray(outputs(P0 + e, contact)) - np.asarray(outputs(P0 - e, contact))) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, rtol=2e-3, err_msg=name)
        assert np.all(np.abs(J[:, i]) > 0), name


@pytest.mark.slow
def test_jit_and_vmap_match_plain_call():
    contact = jt.ExactContact()
    plain = np.stack([np.asarray(outputs(P0 * f, contact)) for f in (0.8, 1.0, 1.3)])
    batch = jnp.asarray(np.stack([P0 * f for f in (0.8, 1.0, 1.3)]))
    jitted = np.stack([np.asarray(jax.jit(outputs)(b, contact)) for b in batch])
    vmapped = np.asarray(jax.vmap(outputs, in_axes=(0, None))(batch, contact))
    np.testing.assert_allclose(jitted, plain, rtol=1e-7)  # solve round-off ~1e-8
    np.testing.assert_allclose(vmapped, plain, rtol=1e-7)
    g_plain = np.asarray(jax.grad(lambda p: outputs(p, contact)[1])(batch[1]))
    g_vmap = np.asarray(jax.vmap(jax.grad(lambda p: outputs(p, contact)[1]))(batch))[1]
    np.testing.assert_allclose(g_vmap, g_plain, rtol=1e-7)


def test_smooth_tends_to_exact():
    s = jt.CosineSettlement(0.010, 10.0, 70.0)
    exact = jt.solve_static(TRACK, s)
    errs = []
    for w in (1e-5, 1e-6, 1e-7):
        smooth = jt.solve_static(TRACK, s, contact=jt.SmoothContact(w))
        assert bool(smooth.converged)
        errs.append(float(jnp.max(jnp.abs(smooth.z_base - exact.z_base))))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-3 * float(jnp.max(exact.z_base))


@pytest.mark.parametrize("contact", [jt.ExactContact(), jt.SmoothContact(1e-6)], ids=["exact", "smooth"])
def test_gradient_finite_across_contact_switches(contact):
    """No NaN or inf where nodes lose or regain contact, nor at g = 0 in the laws."""
    def total_support(a):
        return jnp.sum(jt.solve_static(TRACK, jt.CosineSettlement(a, 10.0, 70.0), contact=contact).subgrade_force)

    amps = jnp.linspace(0.0005, 0.03, 7)  # the contact set changes between these
    grads = np.asarray(jax.vmap(jax.grad(total_support))(amps))
    assert np.all(np.isfinite(grads))
    for g in (0.0, 1e-300, -1e-300):
        assert np.isfinite(float(jax.grad(contact.compression)(g)))
        assert np.isfinite(float(jax.grad(lambda x: contact.linearise(x)[1])(g)))
