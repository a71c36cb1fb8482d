"""An independent check of the static solve: the same track by the stiffness method.

Cubic Hermite (Euler-Bernoulli) beam elements between every pair of adjacent
nodes, consistent nodal loads for the self-weight, springs between layers,
assembled and solved with plain numpy. For point loads at nodes and uniform
loads this element reproduces the exact beam deflection at the nodes, so it
must agree with the flexibility method to round-off: a different route to the
same physics, sharing no code with ``jaxtrack.static``.
"""

import numpy as np


def _beam(K, f, dofs, x, EI, q):
    """Assemble a beam through nodes ``x`` into K, f; dofs[i] = (w, theta) indices."""
    for e in range(len(x) - 1):
        l = x[e + 1] - x[e]
        ke = EI / l**3 * np.array([
            [12, 6 * l, -12, 6 * l],
            [6 * l, 4 * l * l, -6 * l, 2 * l * l],
            [-12, -6 * l, 12, -6 * l],
            [6 * l, 2 * l * l, -6 * l, 4 * l * l],
        ])
        fe = q * l * np.array([0.5, l / 12, 0.5, -l / 12])
        idx = [*dofs[e], *dofs[e + 1]]
        K[np.ix_(idx, idx)] += ke
        f[idx] += fe


def _spring(K, i, j, k):
    K[i, i] += k
    K[j, j] += k
    K[i, j] -= k
    K[j, i] -= k


def solve_fe(track, settlement_fn, loads=(), max_iter=100):
    """Nodal deflections (m) of rail, slabs, base and the contact set, exact contact law.

    ``loads``: (x, P) pairs on the rail; each x must be a fastener position.
    The rail and base are simply supported at the track ends, at the settled
    subgrade level there, as in jaxtrack.
    """
    geo = track.geometry
    g = float(track.g)
    xr = np.concatenate([[geo.x_start], geo.x_rail, [geo.x_end]])
    xb = np.concatenate([[geo.x_start], geo.x_base, [geo.x_end]])
    n, n2 = geo.x_slab.shape
    half = 0.5 * track.slab_length
    xs = [np.concatenate([[c - half], geo.x_slab[m], [c + half]]) for m, c in enumerate(geo.slab_centre)]

    count = 0

    def new(k):
        nonlocal count
        out = np.arange(count, count + 2 * k).reshape(k, 2)
        count += 2 * k
        return out

    rail, slabs, base = new(len(xr)), [new(len(x)) for x in xs], new(len(xb))
    K0 = np.zeros((count, count))
    f = np.zeros(count)
    _beam(K0, f, rail, xr, float(track.rail_EI), float(track.rail_weight))
    for m in range(n):
        _beam(K0, f, slabs[m], xs[m], float(track.slab_EI), float(track.slab_mass) * g)
    _beam(K0, f, base, xb, float(track.base_EI), float(track.base_mass) * g)
    k1, k2, k3 = float(track.fastener_stiffness), float(track.mortar_stiffness), float(track.subgrade_stiffness)
    for i, flat in enumerate(geo.fastener_slab_node):
        m, j = divmod(int(flat), n2)
        _spring(K0, rail[i + 1, 0], slabs[m][j + 1, 0], k1)
    for flat, kb in enumerate(geo.slab_base_node):
        m, j = divmod(flat, n2)
        _spring(K0, slabs[m][j + 1, 0], base[kb + 1, 0], k2)
    for x, P in loads:
        i = int(np.argmin(np.abs(xr - x)))
        assert abs(xr[i] - x) < 1e-9, "FE reference takes loads at fastener positions only"
        f[rail[i, 0]] += P

    z0 = np.asarray(settlement_fn(xb[1:-1]), float)
    ends = np.asarray([settlement_fn(np.array([geo.x_start]))[0], settlement_fn(np.array([geo.x_end]))[0]], float)
    fixed = np.array([rail[0, 0], rail[-1, 0], base[0, 0], base[-1, 0]])
    fixed_val = np.array([ends[0], ends[1], ends[0], ends[1]])
    free = np.setdiff1d(np.arange(count), fixed)
    sub = base[1:-1, 0]

    H = np.ones(len(z0))
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is returned)
        K = K0.copy()
        rhs = f.copy()
        K[sub, sub] += k3 * H
        rhs[sub] += k3 * H * z0
        u = np.zeros(count)
        u[fixed] = fixed_val
        u[free] = np.linalg.solve(K[np.ix_(free, free)], rhs[free] - K[np.ix_(free, fixed)] @ fixed_val)
        H_new = (u[sub] - z0 > 0).astype(float)
        if np.array_equal(H_new, H):
            break
        H = H_new
    return {
        "z_rail": u[rail[1:-1, 0]],
        "z_slab": np.stack([u[s[1:-1, 0]] for s in slabs]),
        "z_base": u[sub],
        "contact": H,
        "iterations": it,
    }
