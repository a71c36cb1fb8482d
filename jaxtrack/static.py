"""Stage 1: the track settling under its own weight onto the settled subgrade.

The semi-analytical flexibility method of the paper (Sec. 3.1, Eqs. 1-8):
each layer's deflection is written with the influence functions of
``influence`` -- rail and base simply supported at the track ends, each slab
simply supported on its end mortar nodes plus a rigid motion fixed by the
slab's own equilibrium -- and coupled through the fastener, mortar and
subgrade springs. The subgrade engagement ``H`` (Eq. 7) is found by successive
approximation from full contact.

Two things differ from a literal transcription of Eq. 8, neither changing the
model: the slabs' rigid motions are kept as unknowns with their force and
moment equilibrium as equations (Eqs. 3-4 leave the two end-node equations
implicit), and everything above the base is condensed onto the base nodes
once, so that each contact iteration solves an M x M system only.

Differentiation: implicit, through ``jaxtrack.fixed_point`` (the loop on
stop-gradient values, then one live Newton step at the converged state), so
gradients are exact and cost one extra linear solve, independent of the
number of iterations.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._pytree import check_finite, check_range, enforce, pytree_dataclass, static
from .contact import ExactContact
from .fixed_point import RESULTS, fixed_point
from .influence import chord_flexibility, simply_supported_point, simply_supported_uniform
from .settlement import as_settlement, check_on_track
from .track import Track

__all__ = ["StaticResult", "solve_static", "rail_deflection_at", "base_deflection_at"]


@pytree_dataclass
class StaticResult:
    """The settled track. SI units; z positive downward; forces compression positive."""

    x_rail: jnp.ndarray  # (N,) m, fastener positions
    z_rail: jnp.ndarray  # (N,) m
    x_slab: jnp.ndarray  # (n_slabs, N2) m
    z_slab: jnp.ndarray  # (n_slabs, N2) m
    x_base: jnp.ndarray  # (M,) m
    z_base: jnp.ndarray  # (M,) m
    settlement: jnp.ndarray  # (M,) Z_0 at the subgrade nodes, m
    gap: jnp.ndarray  # (M,) void between base and settled subgrade, max(Z_0 - Z_b, 0), m
    contact: jnp.ndarray  # (M,) engagement H in [0, 1] (exactly 0/1 for ExactContact)
    fastener_force: jnp.ndarray  # (N,) N
    mortar_force: jnp.ndarray  # (n_slabs, N2) N
    subgrade_force: jnp.ndarray  # (M,) N
    end_reactions: jnp.ndarray  # (4,) N: rail left, rail right, base left, base right
    rail_loads_x: jnp.ndarray  # (P,) m, external point loads on the rail
    rail_loads: jnp.ndarray  # (P,) N, downward
    iterations: jnp.ndarray  # contact iterations (linear solves) until convergence
    converged: jnp.ndarray  # bool
    cycling: jnp.ndarray  # bool: the contact set alternated between two states
    result: jnp.ndarray  # a fixed_point.RESULTS code (invalid_input only with throw=False)
    track: Track  # what was solved: the read-outs and plots take the result alone
    settlement_profile: object  # the settlement profile (``settlement`` is its nodal values)
    max_iter: int = static(100)


def solve_static(
    track: Track,
    settlement=None,
    *,
    contact=None,
    rail_loads_x=None,
    rail_loads=None,
    max_iter: int = 100,
    tol: float = 1e-10,
    throw: bool = True,
) -> StaticResult:
    """Settle ``track`` onto ``settlement`` (a profile from ``jaxtrack.settlement``).

    ``contact`` is ``ExactContact()`` (default, the paper's step law) or
    ``SmoothContact(width)``. Optional point loads ``rail_loads`` (N, downward)
    act on the rail at ``rail_loads_x`` (m). Convergence: the base deflection
    changes by at most ``tol`` (m) in one iteration; for the exact law that
    means the contact set repeated. Works under ``jit``, ``vmap`` and ``grad``.

    Parameters outside their ranges raise ``ValueError`` at once when concrete;
    traced (under ``jit``/``vmap``) they raise when the program runs, unless
    ``throw=False``, which returns ``result == RESULTS.invalid_input`` instead.
    Non-convergence never raises: see ``result``, ``converged`` and ``cycling``.
    """
    contact = ExactContact() if contact is None else contact
    settlement = as_settlement(settlement)
    check_on_track(settlement, track)
    if rail_loads_x is None:
        rail_loads_x = jnp.zeros((0,))
        rail_loads = jnp.zeros((0,))
    elif rail_loads is None:
        raise ValueError("rail_loads must be given with rail_loads_x")
    check_range("rail_loads_x", rail_loads_x, track.x_start, track.x_end, unit="m")
    check_finite("rail_loads", rail_loads, "N")
    check_range("max_iter", max_iter, 1)
    check_range("tol", tol, 0.0, lo_open=True, unit="m")
    if jnp.shape(rail_loads_x) != jnp.shape(rail_loads):
        raise ValueError(
            f"rail_loads_x and rail_loads must have the same shape; "
            f"got {jnp.shape(rail_loads_x)} and {jnp.shape(rail_loads)}"
        )
    track, settlement, contact, ok = enforce(track, settlement, contact, throw=throw)
    return _solve(track, settlement, contact, jnp.asarray(rail_loads_x), jnp.asarray(rail_loads),
                  ok, max_iter, tol)


@functools.partial(jax.jit, static_argnames=("max_iter",))
def _solve(track, settlement, contact, load_x, load_p, ok, max_iter, tol):
    geo = track.geometry
    x_base = jnp.asarray(geo.x_base)
    # Solve relative to the line through the settled track ends, where the
    # rail and base supports sit: subtracting this rigid motion keeps it out
    # of the round-off (~1e-8 of the solved displacements).
    line = _end_line(track, settlement)
    z0 = settlement(x_base) - line(x_base)
    k3 = track.subgrade_stiffness
    S0, c0, W3, back = _condensed(track, load_x, load_p)

    def step(z_b, params):
        S0, c0, W3, k3, z0, contact = params
        h, r = contact.linearise(z_b - z0)
        A = S0 + k3 * W3 * h[None, :]
        return jnp.linalg.solve(A, c0 + k3 * (W3 @ (h * z0 - r))), None

    # full contact to begin with (paper Sec. 3.1.4, step i): a state far on the compressed
    # side; the exact law's contact set can alternate between two states, which ends the loop
    sol = fixed_point(step, z0 + 1.0, (S0, c0, W3, k3, z0, contact),
                      close=lambda a, b: jnp.max(jnp.abs(a - b)) <= tol, max_iter=max_iter,
                      detect_cycles=True)
    z_b, iterations = sol.x, sol.iterations
    result = jnp.where(ok, sol.result, RESULTS.invalid_input)
    converged = result == RESULTS.successful
    cycling = sol.result == RESULTS.cycling
    return _result(track, settlement, contact, load_x, load_p, z_b, z0, back, line,
                   iterations, converged, cycling, result, max_iter)


def _end_line(track, settlement):
    """The straight line through the settlement at the two track ends."""
    d_left = settlement(jnp.asarray(track.x_start))
    d_right = settlement(jnp.asarray(track.x_end))
    return lambda x: d_left + (d_right - d_left) * (x - track.x_start) / track.length


def _condensed(track, load_x, load_p):
    """Condense the rail, slab and rigid-motion unknowns onto the base nodes.

    Returns ``S0, c0, W3, back`` with the base equation
    ``(S0 + k3 W3 diag(H)) Z_b = c0 + k3 W3 (H Z_0 - r)`` and ``back(Z_b)``
    giving ``(Z_r, Z_s, a)``.
    """
    geo = track.geometry
    n, n2 = geo.x_slab.shape
    N, M = geo.x_rail.size, geo.x_base.size
    S = n * n2
    L = track.length
    k1, k2 = track.fastener_stiffness, track.mortar_stiffness
    dtype = jnp.result_type(float)

    xr = jnp.asarray(geo.x_rail - geo.x_start)
    xb = jnp.asarray(geo.x_base - geo.x_start)
    W1 = simply_supported_point(xr[:, None], xr[None, :], L, track.rail_EI)
    u1 = simply_supported_uniform(xr, L, track.rail_EI)
    W1p = simply_supported_point(xr[:, None], (load_x - geo.x_start)[None, :], L, track.rail_EI)
    W3 = simply_supported_point(xb[:, None], xb[None, :], L, track.base_EI)
    u3 = simply_supported_uniform(xb, L, track.base_EI)
    W2, u2 = chord_flexibility(geo.x_slab[0], track.slab_EI, track.slab_length)

    fsn, sbn = geo.fastener_slab_node, geo.slab_base_node
    # 0/1 masks: slab nodes with a fastener, base nodes with a mortar spring
    has_f = np.zeros(S)
    has_f[fsn] = 1.0
    has_m = np.zeros(M)
    has_m[sbn] = 1.0
    eye_n = jnp.eye(n, dtype=dtype)
    W2b = jnp.kron(eye_n, W2)
    local = jnp.asarray(geo.x_slab[0] - geo.x_slab[0].mean())
    Phi = jnp.kron(eye_n, jnp.stack([jnp.ones_like(local), local], axis=1))  # (S, 2n)

    q_r = track.rail_weight
    q_s = track.slab_mass * track.g
    q_b = track.base_mass * track.g

    # The fastener/mortar incidence is applied by indexing (gathers and
    # scatters) rather than by 0/1 matrix products, which XLA would
    # constant-fold at great compile-time cost.
    W1_Bs = jnp.zeros((N, S), dtype).at[:, fsn].set(W1)
    # rows: rail (N), slab nodes (S), slab equilibrium (2n, divided by k2 for scale)
    A11 = jnp.block([
        [jnp.eye(N, dtype=dtype) + k1 * W1, -k1 * W1_Bs, jnp.zeros((N, 2 * n), dtype)],
        [-k1 * W2b[:, fsn], jnp.eye(S, dtype=dtype) + (k1 * has_f + k2)[None, :] * W2b, -Phi],
        [(k1 / k2) * Phi[fsn].T, -((k1 / k2) * has_f[:, None] * Phi + Phi).T,
         jnp.zeros((2 * n, 2 * n), dtype)],
    ])
    A12 = jnp.concatenate([
        jnp.zeros((N, M), dtype),
        jnp.zeros((S, M), dtype).at[:, sbn].set(-k2 * W2b),
        jnp.zeros((2 * n, M), dtype).at[:, sbn].set(Phi.T),
    ], axis=0)
    gravity = jnp.tile(jnp.array([1.0, 0.0], dtype), n) * (-q_s * track.slab_length / k2)
    b1 = jnp.concatenate([q_r * u1 + W1p @ load_p, q_s * jnp.tile(u2, n), gravity])

    sol = jnp.linalg.solve(A11, jnp.concatenate([A12, b1[:, None]], axis=1))
    X, y = sol[:, :M], sol[:, M]
    # the base rows' coupling to the slabs is -k2 W3 Bb^T Z_s, with Bb^T a scatter
    W3_BbT = W3[:, sbn]
    S0 = jnp.eye(M, dtype=dtype) + k2 * W3 * has_m[None, :] + k2 * W3_BbT @ X[N:N + S]
    c0 = q_b * u3 + k2 * W3_BbT @ y[N:N + S]

    def back(z_b):
        upper = y - X @ z_b
        return upper[:N], upper[N:N + S].reshape(n, n2), upper[N + S:]

    return S0, c0, W3, back


def _result(track, settlement, contact, load_x, load_p, z_b, z0, back, line, iterations,
            converged, cycling, result, max_iter):
    """Forces from the solution relative to the end line, then the line added back."""
    geo = track.geometry
    z_r, z_s, _ = back(z_b)
    g = z_b - z0
    f1 = track.fastener_stiffness * (z_r - z_s.ravel()[geo.fastener_slab_node])
    f2 = track.mortar_stiffness * (z_s - z_b[geo.slab_base_node].reshape(z_s.shape))
    f3 = track.subgrade_stiffness * contact.compression(g)
    x_r, x_s, x_b = (jnp.asarray(a) for a in (geo.x_rail, geo.x_slab, geo.x_base))
    return StaticResult(
        x_rail=x_r, z_rail=z_r + line(x_r),
        x_slab=x_s, z_slab=z_s + line(x_s),
        x_base=x_b, z_base=z_b + line(x_b),
        settlement=z0 + line(x_b), gap=jnp.maximum(-g, 0.0), contact=contact.engagement(g),
        fastener_force=f1, mortar_force=f2, subgrade_force=f3,
        end_reactions=_end_reactions(track, f1, f2, f3, load_x, load_p),
        rail_loads_x=load_x, rail_loads=load_p,
        iterations=iterations, converged=converged, cycling=cycling, result=result,
        track=track, settlement_profile=settlement, max_iter=max_iter,
    )


def _end_reactions(track, f1, f2, f3, load_x, load_p):
    """Reactions of the simply supported rail and base at the track ends (upward, N)."""
    geo = track.geometry
    L = track.length

    def reactions(x, down, q):
        xi = (x - geo.x_start) / L
        right = jnp.sum(down * xi) + 0.5 * q * L
        left = jnp.sum(down) + q * L - right
        return left, right

    rail_x = jnp.concatenate([jnp.asarray(geo.x_rail), load_x])
    rail_l, rail_r = reactions(rail_x, jnp.concatenate([-f1, load_p]), track.rail_weight)
    base_down = jnp.zeros(geo.x_base.size, f3.dtype).at[geo.slab_base_node].add(f2.ravel()) - f3
    base_l, base_r = reactions(jnp.asarray(geo.x_base), base_down, track.base_mass * track.g)
    return jnp.stack([rail_l, rail_r, base_l, base_r])


def rail_deflection_at(result: StaticResult, x):
    """Rail deflection (m) at any positions ``x`` (m) from the fastener forces (Eq. 1)."""
    track, settlement = result.track, result.settlement_profile
    geo = track.geometry
    L, EI = track.length, track.rail_EI
    s = jnp.asarray(x) - geo.x_start
    xr = jnp.asarray(geo.x_rail) - geo.x_start
    w = -simply_supported_point(s[..., None], xr, L, EI) @ result.fastener_force
    w += simply_supported_point(s[..., None], result.rail_loads_x - geo.x_start, L, EI) @ result.rail_loads
    w += track.rail_weight * simply_supported_uniform(s, L, EI)
    return w + _end_line(track, settlement)(jnp.asarray(x))


def base_deflection_at(result: StaticResult, x):
    """Base deflection (m) at any positions ``x`` (m) from the mortar and subgrade forces (Eq. 5)."""
    track, settlement = result.track, result.settlement_profile
    geo = track.geometry
    L, EI = track.length, track.base_EI
    s = jnp.asarray(x) - geo.x_start
    xb = jnp.asarray(geo.x_base) - geo.x_start
    down = jnp.zeros(geo.x_base.size).at[geo.slab_base_node].add(result.mortar_force.ravel())
    down -= result.subgrade_force
    w = simply_supported_point(s[..., None], xb, L, EI) @ down
    w += track.base_mass * track.g * simply_supported_uniform(s, L, EI)
    return w + _end_line(track, settlement)(jnp.asarray(x))


