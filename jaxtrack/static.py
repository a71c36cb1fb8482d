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

The condensation and the read-outs belong to the track family
(``AbstractTrack.static_operators`` / ``static_fields``, and which of its springs are
tensionless: ``contact_offsets``, ``StaticOperators.stiffness``; CRTS I in
``jaxtrack._crts1``, its subgrade springs); this module is the contact iteration on
those springs, the same for every family.

Differentiation: implicit, through ``jaxtrack.fixed_point`` (the loop on
stop-gradient values, then one live Newton step at the converged state), so
gradients are exact and cost one extra linear solve, independent of the
number of iterations.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._pytree import check_finite, check_range, enforce, pytree_dataclass, readable_errors, static
from ._types import ArrayLike
from .contact import ContactLaw, ExactContact
from .fixed_point import RESULTS, fixed_point
from .settlement import AbstractSettlement, as_settlement, check_on_track
from .track import AbstractTrack

__all__ = ["StaticResult", "solve_static", "rail_deflection_at", "base_deflection_at"]


@pytree_dataclass
class StaticResult:
    """The settled track. SI units; z positive downward; forces compression positive."""

    x_rail: Float[Array, " N"]
    """m, fastener positions."""
    z_rail: Float[Array, " N"]
    """m, the rail's deflection at the fasteners."""
    layers: dict[str, Array]
    """The family's own fields between rail and base (``track.layer_names[1:-1]``): for
    each layer ``x_<name>`` (m, its nodes) and ``z_<name>`` (m, its deflection there), and
    each inner spring's ``<name>_force`` (N, ``track.spring_names[1:-1]``); CRTS I:
    ``x_slab``, ``z_slab`` (n_slabs, N2) and ``mortar_force`` (n_slabs, N2)."""
    x_base: Float[Array, " M"]
    """m, the concrete base's nodes (the subgrade springs' positions)."""
    z_base: Float[Array, " M"]
    """m, the base's deflection at its nodes."""
    settlement: Float[Array, " M"]
    """Z_0 at the subgrade nodes, m."""
    gap: Float[Array, " M"]
    """Void between base and settled subgrade, max(Z_0 - Z_b, 0), m."""
    contact: Float[Array, " M"]
    """Engagement H in [0, 1] (exactly 0/1 for ExactContact)."""
    compression: Float[Array, " Mc"]
    """m, each tensionless spring's compression coordinate less its offset (negative: open,
    a void); CRTS I: ``z_base - settlement`` at the subgrade nodes."""
    fastener_force: Float[Array, " N"]
    """N, each fastener's force (compression +; negative: rail pulled up)."""
    subgrade_force: Float[Array, " M"]
    """N, each subgrade spring's force (0 where the base has lost contact)."""
    end_reactions: Float[Array, " 4"]
    """N: rail left, rail right, base left, base right."""
    rail_loads_x: Float[Array, " P"]
    """m, external point loads on the rail."""
    rail_loads: Float[Array, " P"]
    """N, downward."""
    iterations: jnp.ndarray
    """Contact iterations (linear solves) until convergence."""
    converged: jnp.ndarray
    """bool: the contact iteration converged (``result`` is ``RESULTS.successful``)."""
    cycling: jnp.ndarray
    """bool: the contact set alternated between two states."""
    result: jnp.ndarray
    """A fixed_point.RESULTS code (invalid_input only with throw=False)."""
    track: AbstractTrack
    """What was solved: the read-outs and plots take the result alone."""
    settlement_profile: AbstractSettlement
    """The settlement profile (``settlement`` is its nodal values)."""
    max_iter: int = static(100)
    """The contact iterations allowed."""


@readable_errors
def solve_static(
    track: AbstractTrack,
    settlement: AbstractSettlement | None = None,
    *,
    contact: ContactLaw | None = None,
    rail_loads_x: Float[ArrayLike, " P"] | None = None,
    rail_loads: Float[ArrayLike, " P"] | None = None,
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

    Args:
        track: the track (``Track``, or another ``AbstractTrack``).
        settlement: a settlement profile (callable x -> Z_0, m); default none.
        contact: ``ExactContact()`` (default) or ``SmoothContact(width)``.
        rail_loads_x: (P,) m, where point loads act on the rail.
        rail_loads: (P,) N, downward.
        max_iter: contact iterations at most.
        tol: m, the convergence tolerance on the base deflection.
        throw: raise on invalid traced inputs (False: a result code instead).

    Returns:
        A ``StaticResult`` (positions, deflections and forces at the nodes, SI).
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
    # Solve relative to the line through the settled track ends, where the
    # rail and base supports sit: subtracting this rigid motion keeps it out
    # of the round-off (~1e-8 of the solved displacements).
    line = track.end_line(settlement)
    d = track.contact_offsets(settlement, line)
    ops = track.static_operators(load_x, load_p)

    def step(u, params):
        S0, c0, W, k, d, contact = params  # W: the tensionless springs' flexibility
        h, r = contact.linearise(u - d)
        A = S0 + k * W * h[None, :]  # k (Mc,) or one for all: it scales W's columns
        # one stiffness for all: the product in the order the paper's model always took,
        # which its ill-conditioned flexibility system (~1e8) would turn into 1e-9 changes
        load = k * (W @ (h * d - r)) if jnp.ndim(k) == 0 else W @ (k * (h * d - r))
        return jnp.linalg.solve(A, c0 + load), None

    # full contact to begin with (paper Sec. 3.1.4, step i): a state far on the compressed
    # side; the exact law's contact set can alternate between two states, which ends the loop
    sol = fixed_point(step, d + 1.0, (ops.S0, ops.c0, ops.W, ops.stiffness, d, contact),
                      close=lambda a, b: jnp.max(jnp.abs(a - b)) <= tol, max_iter=max_iter,
                      detect_cycles=True)
    u, iterations = sol.x, sol.iterations
    result = jnp.where(ok, sol.result, RESULTS.invalid_input)
    converged = result == RESULTS.successful
    cycling = sol.result == RESULTS.cycling
    return StaticResult(
        **track.static_fields(contact, ops, u, d, line, load_x, load_p), compression=u - d,
        rail_loads_x=load_x, rail_loads=load_p, iterations=iterations, converged=converged,
        cycling=cycling, result=result, track=track, settlement_profile=settlement,
        max_iter=max_iter)


# one program per result layout and shape of x, not a dozen eager operations
@jax.jit
def rail_deflection_at(result: StaticResult,
                       x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
    """Rail deflection (m) at any positions ``x`` (m) from the fastener forces (Eq. 1).

    Args:
        result: a ``StaticResult``.
        x: m, positions (any shape).

    Returns:
        The rail deflection (m, z down) at ``x``, shaped like it.
    """
    return result.track.rail_deflection_at(result, x)


# one program per result layout and shape of x, not a dozen eager operations
@jax.jit
def base_deflection_at(result: StaticResult,
                       x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
    """Base deflection (m) at any positions ``x`` (m) from the mortar and subgrade forces (Eq. 5).

    Args:
        result: a ``StaticResult``.
        x: m, positions (any shape).

    Returns:
        The base deflection (m, z down) at ``x``, shaped like it.
    """
    return result.track.base_deflection_at(result, x)
