"""The same static algorithm as ``jaxtrack.static`` in plain numpy: the baseline.

Same influence matrices, same condensation onto the base nodes, same
successive approximation on the contact set from full contact.
"""

import numpy as np


def _ss_point(x, xi, L, EI):
    a = np.minimum(x, xi)
    b = L - np.maximum(x, xi)
    return a * b * (L**2 - a**2 - b**2) / (6.0 * EI * L)


def _ss_uniform(x, L, EI):
    return x * (L**3 - 2.0 * L * x**2 + x**3) / (24.0 * EI)


def solve_static_numpy(track, z0_fn, max_iter=100):
    geo = track.geometry
    n, n2 = geo.x_slab.shape
    N, M, S = geo.x_rail.size, geo.x_base.size, n * n2
    L = track.length
    k1, k2, k3 = (float(v) for v in (track.fastener_stiffness, track.mortar_stiffness,
                                     track.subgrade_stiffness))
    EIr, EIs, EIb = (float(v) for v in (track.rail_EI, track.slab_EI, track.base_EI))
    g = float(track.g)
    q_r, q_s, q_b = float(track.rail_weight), float(track.slab_mass) * g, float(track.base_mass) * g
    xr, xb = geo.x_rail - geo.x_start, geo.x_base - geo.x_start
    W1 = _ss_point(xr[:, None], xr[None, :], L, EIr)
    W3 = _ss_point(xb[:, None], xb[None, :], L, EIb)
    s = geo.x_slab[0] - geo.x_slab[0][0]
    span = s[-1]
    e = 0.5 * (track.slab_length - span)
    W2 = _ss_point(s[:, None], s[None, :], span, EIs)
    u2 = _ss_uniform(s, span, EIs) - 0.25 * e**2 * s * (span - s) / EIs
    fsn, sbn = geo.fastener_slab_node, geo.slab_base_node
    has_f = np.zeros(S)
    has_f[fsn] = 1
    has_m = np.zeros(M)
    has_m[sbn] = 1
    W2b = np.kron(np.eye(n), W2)
    local = geo.x_slab[0] - geo.x_slab[0].mean()
    Phi = np.kron(np.eye(n), np.stack([np.ones(n2), local], 1))
    W1_Bs = np.zeros((N, S))
    W1_Bs[:, fsn] = W1
    A11 = np.block([
        [np.eye(N) + k1 * W1, -k1 * W1_Bs, np.zeros((N, 2 * n))],
        [-k1 * W2b[:, fsn], np.eye(S) + (k1 * has_f + k2)[None, :] * W2b, -Phi],
        [(k1 / k2) * Phi[fsn].T, -((k1 / k2) * has_f[:, None] * Phi + Phi).T, np.zeros((2 * n, 2 * n))],
    ])
    A12 = np.zeros((N + S + 2 * n, M))
    A12[N:N + S][:, sbn] = -k2 * W2b
    A12[N + S:][:, sbn] = Phi.T
    b1 = np.concatenate([q_r * _ss_uniform(xr, L, EIr), q_s * np.tile(u2, n),
                         np.tile([1.0, 0.0], n) * (-q_s * track.slab_length / k2)])
    sol = np.linalg.solve(A11, np.concatenate([A12, b1[:, None]], 1))
    X, y = sol[:, :M], sol[:, M]
    W3_BbT = W3[:, sbn]
    S0 = np.eye(M) + k2 * W3 * has_m[None, :] + k2 * W3_BbT @ X[N:N + S]
    c0 = q_b * _ss_uniform(xb, L, EIb) + k2 * W3_BbT @ y[N:N + S]
    z0 = z0_fn(geo.x_base)
    H = np.ones(M)
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is returned)
        z_b = np.linalg.solve(S0 + k3 * W3 * H[None, :], c0 + k3 * W3 @ (H * z0))
        H_new = (z_b - z0 > 0).astype(float)
        if np.array_equal(H_new, H):
            break
        H = H_new
    return z_b, it
