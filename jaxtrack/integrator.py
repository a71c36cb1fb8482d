"""Zhai's explicit two-step integrator (paper Eq. 18) as nested ``lax.scan``s.

    X_{n+1} = X_n + V_n dt + (1/2 + psi) A_n dt^2 - psi A_{n-1} dt^2
    V_{n+1} = V_n + (1 + phi) A_n dt - phi A_{n-1} dt

The first step uses psi = phi = 0 (paper Sec. 3.2.3); seeding A_{-1} = A_0
does exactly that without a branch. One acceleration evaluation per step.

The loop carry is ``(X, V, A_prev)``. Small per-step outputs are stacked by
the inner scan over ``block`` steps; larger "field" outputs are taken once per
block by the outer scan, so the full state of every step is never kept. What
the steps need that does not depend on the state (``inputs``: where the wheels
are, the rail profile under them) is evaluated for a whole block at once and
fed to the inner scan, one vectorised kernel per block instead of a few small
ones per step.

Reverse mode (``checkpoint``; forward runs are unaffected):

* ``"step"`` (default): each step is rematerialised, so the only residual kept
  per step is the carry, 3 x n_dof floats (146 MB for the default 10 000-step
  run). On XLA's CPU backend this is also the fastest: stacking the dozens of
  per-step residuals costs more kernels than recomputing the step (measured:
  gradient 2.5x the forward time, against 3.3x without rematerialisation).
* ``"nested"``: blocks are rematerialised too (binomial-style two levels), so
  memory grows with the number of blocks plus one block, not with the steps;
  ~30 % slower than ``"step"``. For runs much longer than the default.
* ``None``: plain reverse mode, every residual of every step kept.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["zhai_integrate", "zhai_spectral_radius", "zhai_stability_limit"]


CHECKPOINTS = (None, "step", "nested")


def zhai_integrate(accel, fields, X0, V0, *, dt, n_blocks, block, psi=0.5, phi=0.5,
                   checkpoint="step", A_prev=None, inputs=None):
    """Integrate ``n_blocks * block`` steps.

    ``accel(X, V, u) -> (A, out)`` gives the accelerations at a step and a
    pytree of per-step outputs; ``u`` is the step's slice of ``inputs(n)``,
    a pytree with the leading shape of the integer step numbers ``n`` (by
    default the step number itself). ``fields(X, V, n)`` gives the per-block
    outputs at the first step ``n`` of each block. Returns ``(final carry,
    outs, fields)`` with ``outs`` leaves of leading size ``n_blocks * block``.
    ``A_prev`` continues an earlier run from its final carry's accelerations
    (default: a first step, A_{-1} = A_0).
    """
    inputs = _step_number if inputs is None else inputs
    A0 = accel(X0, V0, inputs(jnp.asarray(0)))[0] if A_prev is None else A_prev

    def step(carry, u):
        X, V, A_prev = carry
        A, out = accel(X, V, u)
        X_next = X + dt * V + dt * dt * ((0.5 + psi) * A - psi * A_prev)
        V_next = V + dt * ((1.0 + phi) * A - phi * A_prev)
        return (X_next, V_next, A), out

    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint must be one of {CHECKPOINTS}; got {checkpoint!r}")
    inner = step if checkpoint is None else jax.checkpoint(step)

    def run_block(carry, steps):
        return jax.lax.scan(inner, carry, steps)

    if checkpoint == "nested":
        run_block = jax.checkpoint(run_block)

    def outer(carry, b):
        X, V, _ = carry
        first = b * block
        f = fields(X, V, first)
        carry, outs = run_block(carry, inputs(first + jnp.arange(block)))
        return carry, (outs, f)

    carry, (outs, flds) = jax.lax.scan(outer, (X0, V0, A0), jnp.arange(n_blocks))
    outs = jax.tree_util.tree_map(lambda a: a.reshape((n_blocks * block,) + a.shape[2:]), outs)
    return carry, outs, flds


def _step_number(n):
    return n


def zhai_spectral_radius(omega_dt, zeta, psi=0.5, phi=0.5):
    """Spectral radius of one step applied to x'' + 2 zeta w x' + w^2 x = 0 (numpy)."""
    # state (x, v dt, a_prev dt^2); a dt^2 = -W^2 x - 2 zeta W (v dt), W = w dt
    W = omega_dt
    a = np.array([-W * W, -2.0 * zeta * W, 0.0])
    T = np.stack([
        np.array([1.0, 1.0, 0.0]) + (0.5 + psi) * a - psi * np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]) + (1.0 + phi) * a - phi * np.array([0.0, 0.0, 1.0]),
        a,
    ])
    return float(np.max(np.abs(np.linalg.eigvals(T))))


def zhai_stability_limit(zeta, psi=0.5, phi=0.5):
    """Largest w dt for which the scheme is stable at damping ratio ``zeta``.

    2.0 undamped for psi = phi = 1/2; smaller with damping, since the damping
    force is taken explicitly (1.81 at zeta = 0.05, 1.64 at 0.1).
    """
    lo, hi = 0.0, 4.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if zhai_spectral_radius(mid, zeta, psi, phi) <= 1.0 + 1e-12:
            lo = mid
        else:
            hi = mid
    return lo
