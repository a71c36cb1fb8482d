"""The CRTS I family's operators: what ``Track`` hands the static and dynamic stages.

Rail on discrete fasteners, free-free slabs, a continuous base; the stages
themselves (``static``, ``dynamics``) only see the ``AbstractTrack`` methods
that call into this module. Layout-only parts (mode shapes at the nodes,
index maps) are numpy, built once per layout and mode counts and cached;
everything that depends on masses and stiffnesses is JAX, inside the caller's
trace, so it stays differentiable.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ._xla import as_slice
from .contact import StaticOperators
from .influence import chord_flexibility, simply_supported_point, simply_supported_uniform
from .modal import MirroredSines, free_free_roots, free_free_shapes, sine_shapes, sine_shift


def static_operators(track, load_x, load_p) -> StaticOperators:
    """Condense the rail, slab and rigid-motion unknowns onto the base nodes (Eqs. 1-8).

    ``back(Z_b)`` gives ``(Z_r, Z_s, a)``: rail, slab nodes and the slabs' rigid motions.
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

    return StaticOperators(S0, c0, W3, track.subgrade_stiffness, back)


def static_fields(track, contact, ops, z_b, z0, line, load_x, load_p) -> dict:
    """The ``StaticResult`` layer fields from the base solution relative to the end line."""
    geo = track.geometry
    z_r, z_s, _ = ops.back(z_b)
    g = z_b - z0
    f1 = track.fastener_stiffness * (z_r - z_s.ravel()[geo.fastener_slab_node])
    f2 = track.mortar_stiffness * (z_s - z_b[geo.slab_base_node].reshape(z_s.shape))
    f3 = track.subgrade_stiffness * contact.compression(g)
    x_r, x_s, x_b = (jnp.asarray(a) for a in (geo.x_rail, geo.x_slab, geo.x_base))
    return dict(
        x_rail=x_r, z_rail=z_r + line(x_r),
        layers={"x_slab": x_s, "z_slab": z_s + line(x_s), "mortar_force": f2},
        x_base=x_b, z_base=z_b + line(x_b), settlement=z0 + line(x_b),
        gap=jnp.maximum(-g, 0.0), contact=contact.engagement(g),
        fastener_force=f1, subgrade_force=f3,
        end_reactions=_end_reactions(track, f1, f2, f3, load_x, load_p),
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


def rail_deflection_at(track, result, x):
    """Rail deflection (m) at ``x`` from the fastener forces and the loads (Eq. 1)."""
    geo = track.geometry
    L, EI = track.length, track.rail_EI
    s = jnp.asarray(x) - geo.x_start
    xr = jnp.asarray(geo.x_rail) - geo.x_start
    w = -simply_supported_point(s[..., None], xr, L, EI) @ result.fastener_force
    w += simply_supported_point(s[..., None], result.rail_loads_x - geo.x_start, L, EI) @ result.rail_loads
    w += track.rail_weight * simply_supported_uniform(s, L, EI)
    return w + track.end_line(result.settlement_profile)(jnp.asarray(x))


def base_deflection_at(track, result, x):
    """Base deflection (m) at ``x`` from the mortar and subgrade forces (Eq. 5)."""
    geo = track.geometry
    L, EI = track.length, track.base_EI
    s = jnp.asarray(x) - geo.x_start
    xb = jnp.asarray(geo.x_base) - geo.x_start
    down = jnp.zeros(geo.x_base.size).at[geo.slab_base_node].add(result.layers["mortar_force"].ravel())
    down -= result.subgrade_force
    w = simply_supported_point(s[..., None], xb, L, EI) @ down
    w += track.base_mass * track.g * simply_supported_uniform(s, L, EI)
    return w + track.end_line(result.settlement_profile)(jnp.asarray(x))


# --- the modal track (paper Eqs. 10-14) -------------------------------------------------


class _Layout(NamedTuple):
    """What the modal track takes from the layout alone (numpy, read-only)."""

    rail: MirroredSines  # unit mean-square sines at the fasteners
    base: MirroredSines  # at the subgrade nodes
    slab_shapes: np.ndarray  # (n2, ns) unit mean-square free-free modes at the mortar nodes
    rail_integral: np.ndarray  # (nr,) integral of each unit rail sine over the track, m
    base_integral: np.ndarray  # (nb,)
    slab_roots: np.ndarray  # (ns - 2,) b = beta * l of the elastic slab modes
    fast_local: object  # fasteners among a slab's mortar nodes (slice)
    per: int  # grid points per slab period
    first: int  # base node under each slab's first mortar node, within its period
    pad: int  # zeros that make the base nodes whole periods


@functools.lru_cache(maxsize=32)
def _layout(geometry_key, modes_key) -> _Layout:
    """Built once per layout and mode counts; every later trace reuses it."""
    from .track import build_geometry

    geo = build_geometry(*geometry_key)
    n_slabs, x_start, period, slab_length, n1, _, _, grid = geometry_key
    nr, ns, nb = modes_key
    L = n_slabs * period

    def sine_integral(k_max):  # sqrt(2) sin integrates to sqrt(2) L (1 - cos k pi) / (k pi)
        k = np.arange(1, k_max + 1)
        return np.sqrt(2.0) * L * (1.0 - np.cos(k * np.pi)) / (k * np.pi)

    n, n2 = geo.x_slab.shape
    local = geo.x_slab[0] - (geo.slab_centre[0] - 0.5 * slab_length)
    # mortar nodes of slab m are base nodes m * per + first + (0..n2-1): a
    # padded reshape replaces the gather (and the scatter back), which are
    # slow inside a CPU scan
    per = int(round(period / grid))
    first = int(geo.slab_base_node[0])
    expected = (np.arange(n)[:, None] * per + first + np.arange(n2)[None, :]).ravel()
    if not np.array_equal(geo.slab_base_node, expected):
        raise AssertionError("unexpected mortar layout")
    out = _Layout(MirroredSines.at(geo.x_rail - x_start, L, nr),
                  MirroredSines.at(geo.x_base - x_start, L, nb),
                  free_free_shapes(local, slab_length, ns - 2), sine_integral(nr),
                  sine_integral(nb), np.asarray(free_free_roots(ns - 2)),
                  as_slice(np.asarray(geo.fastener_slab_node[:n1])), per, first,
                  n * per - geo.x_base.size)
    for arr in out:
        if isinstance(arr, np.ndarray):
            arr.flags.writeable = False
    return out


class TrackForces(NamedTuple):
    """What ``ModalTrack.forces`` returns, in point order."""

    rail: jnp.ndarray  # (N,) m, the rail at the fasteners
    fastener: jnp.ndarray  # (N,) N
    mortar: jnp.ndarray  # (n, n2) N
    subgrade: jnp.ndarray  # (M,) N


class ModalTrack:
    """The CRTS I track in modal coordinates: state layout, spring forces, modal accelerations.

    State: rail sine modes (nr), slab free-free modes (n_slabs, ns), base sine
    modes (nb), all mass-normalised, so the modal equations read
    ``q'' + w^2 q = (modal force)``. Built inside a trace from the track's
    (possibly traced) physical values and the cached layout.
    """

    def __init__(self, track, modes):
        geo = track.geometry
        lay = _layout(track._geometry_key, (modes.rail, modes.slab, modes.base))
        self.track, self.geo, self._lay = track, geo, lay
        L, g = track.length, track.g
        n, n2 = geo.x_slab.shape
        self.n, self.n1, self.n2 = n, track.fasteners_per_slab, n2
        self.nr, self.ns, self.nb = modes.rail, modes.slab, modes.base

        self.rail_norm = 1.0 / jnp.sqrt(track.rail_mass * L)
        base_norm = 1.0 / jnp.sqrt(track.base_mass * L)
        self._base_norm = base_norm
        self._rail_halves = jnp.asarray(lay.rail.halves) * self.rail_norm
        self._base_halves = jnp.asarray(lay.base.halves) * base_norm
        k_r = np.arange(1, self.nr + 1)
        k_b = np.arange(1, self.nb + 1)
        self.w2_r = track.rail_EI / track.rail_mass * (k_r * np.pi / L) ** 4
        self.w2_b = track.base_EI / track.base_mass * (k_b * np.pi / L) ** 4
        self.grav_r = track.rail_mass * g * self.rail_norm * lay.rail_integral
        self.grav_b = track.base_mass * g * base_norm * lay.base_integral

        ls, ms = track.slab_length, track.slab_mass
        self.Xs = jnp.asarray(lay.slab_shapes) / jnp.sqrt(ms * ls)  # (n2, ns)
        # (ns, n2), and the fasteners' rows stacked on the mortar nodes' rows: each
        # slab product is then one dot with a matrix in the order it is read
        self._slab_modes = jnp.asarray(np.ascontiguousarray(lay.slab_shapes.T)) / jnp.sqrt(ms * ls)
        self._slab_loads = jnp.concatenate([self.Xs[lay.fast_local], -self.Xs])  # (n1 + n2, ns)
        self.fast_local = lay.fast_local
        beta = lay.slab_roots / ls
        self.w2_s = jnp.concatenate([jnp.zeros(2), track.slab_EI / ms * beta**4])
        # only rigid translation feels gravity: the elastic modes integrate to zero
        self.grav_s = jnp.zeros(self.ns).at[0].set(g * jnp.sqrt(ms * ls))
        self.n_track = self.nr + n * self.ns + self.nb

    # --- what the dynamics and the time-step check use
    @property
    def rail(self) -> slice:
        """Where the rail's modes sit in the track state (``rail_shapes_at`` multiplies them)."""
        return slice(0, self.nr)

    # the tensionless springs (the subgrade's): the modes they act on, their compression
    # coordinates' shapes in those modes (less the offsets ``z0`` of ``forces``) and their
    # stiffness, for the initial state's contact iteration
    @property
    def contact_modes(self) -> slice:
        """Where the modes the tensionless springs act on sit in the track state (the base's)."""
        return slice(self.nr + self.n * self.ns, self.n_track)

    @property
    def contact_shapes(self):
        """(M, modes of ``contact_modes``) the base's modes at the subgrade nodes."""
        return jnp.asarray(self._lay.base.dense().T) * self._base_norm

    @property
    def contact_stiffness(self):
        """N/m, each subgrade spring's (one for all)."""
        return self.track.subgrade_stiffness

    @property
    def rail_modes(self):
        """(nr, N) the rail's modes at the fasteners."""
        return jnp.asarray(self._lay.rail.dense()) * self.rail_norm

    def split(self, X):
        """Track state -> (rail (nr,), slabs (n, ns), base (nb,))."""
        a, b = self.nr, self.nr + self.n * self.ns
        return X[:a], X[a:b].reshape(self.n, self.ns), X[b:self.n_track]

    def hand_over(self, X, moved, maps):
        """The modal rows ``X`` (k, n_track) on the segment moved by ``moved`` slabs (traced),
        ``maps`` that move's (rail, base) projections: the slabs that stay pass on, those
        that enter at the front start at rest."""
        P_r, P_b = maps
        a, b = self.nr, self.nr + self.n * self.ns
        slabs = X[:, a:b].reshape(len(X), self.n, self.ns)
        keep = jnp.arange(self.n) < self.n - moved
        slabs = jnp.where(keep[None, :, None], jnp.roll(slabs, -moved, axis=1), 0.0)
        return jnp.concatenate([X[:, :a] @ P_r.T, slabs.reshape(len(X), -1),
                                X[:, b:self.n_track] @ P_b.T], axis=1)

    def rail_shapes_at(self, x):
        """(..., nr) the rail's modes at positions ``x`` (m)."""
        return sine_shapes(jnp.asarray(x) - self.geo.x_start, self.track.length,
                           self.nr) * self.rail_norm

    def forces(self, X, V, z0, contact) -> TrackForces:
        """The rail at the fasteners (m) and the spring forces (N, compression positive).

        ``z0`` (M,) is the settled subgrade relative to the end line at the
        subgrade nodes. States are stacked as rows, (2, modes), and multiplied
        from the left into (modes, points) matrices stored in that order: on
        XLA's CPU backend (jaxlib 0.10, YNNPACK dots) a transposed matrix is
        repacked on every step, 3.5x slower (bench_dynamics.py --kernels).
        """
        t, lay = self.track, self._lay
        qr, T, qb = self.split(X)
        vr, vT, vb = self.split(V)
        zr = lay.rail.synthesise(self._rail_halves, jnp.stack([qr, vr]))  # (2, N): disp., vel.
        zs = jnp.stack([T, vT]) @ self._slab_modes  # (2, n, n2)
        zb = lay.base.synthesise(self._base_halves, jnp.stack([qb, vb]))  # (2, M)
        d1 = zr - zs[:, :, self.fast_local].reshape(2, -1)
        f1 = t.fastener_stiffness * d1[0] + t.fastener_damping * d1[1]
        d2 = zs - self._base_under_slabs(zb)
        f2 = t.mortar_stiffness * d2[0] + t.mortar_damping * d2[1]
        gap = zb[0] - z0
        f3 = (t.subgrade_stiffness * contact.compression(gap)
              + t.subgrade_damping * contact.engagement(gap) * zb[1])
        return TrackForces(zr[0], f1, f2, f3)

    def without_contact(self, forces: TrackForces) -> TrackForces:
        """``forces`` less the tensionless springs' (the subgrade's)."""
        return forces._replace(subgrade=jnp.zeros_like(forces.subgrade))

    def accelerations(self, X, forces: TrackForces, wheel_shapes, wheel_forces):
        """(n_track,) modal accelerations from ``forces()`` and the wheel loads on the rail."""
        lay = self._lay
        qr, T, qb = self.split(X)
        Ar = (self.grav_r - lay.rail.project(self._rail_halves, forces.fastener)
              + wheel_forces @ wheel_shapes - self.w2_r * qr)
        f1_slab = forces.fastener.reshape(self.n, self.n1)
        As = (self.grav_s + jnp.concatenate([f1_slab, forces.mortar], axis=1) @ self._slab_loads
              - self.w2_s * T)
        on_base = self._slabs_onto_base(forces.mortar)
        Ab = (self.grav_b + lay.base.project(self._base_halves, on_base - forces.subgrade)
              - self.w2_b * qb)
        return jnp.concatenate([Ar, As.ravel(), Ab])

    def _base_under_slabs(self, zb):
        """(..., M) base values -> (..., n, n2) at each slab's mortar nodes."""
        lay = self._lay
        lead = zb.shape[:-1]
        padded = jnp.concatenate([zb, jnp.zeros(lead + (lay.pad,), zb.dtype)], axis=-1)
        blocks = padded.reshape(lead + (self.n, lay.per))
        return blocks[..., lay.first:lay.first + self.n2]

    def _slabs_onto_base(self, f2):
        """(n, n2) mortar forces -> (M,) nodal loads on the base."""
        lay = self._lay
        blocks = jnp.pad(f2, ((0, 0), (lay.first, lay.per - lay.first - self.n2)))
        return blocks.ravel()[:self.geo.x_base.size]


def hand_over_maps(track, modes, shifts):
    """(rail, base) projections (len(shifts), n, n) of the sine modes onto a segment moved
    by each of ``shifts`` slabs (``ModalTrack.hand_over``)."""
    L = float(track.length)
    return tuple(np.stack([sine_shift(n, L, k * track.period) for k in shifts])
                 for n in (modes.rail, modes.base))
