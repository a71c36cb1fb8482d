"""The joint detection statistic of repeated passes over one line, and its threshold.

Each pass ``p`` scanned alone gives, for every window and template ``g``, the matched
filter's correlation ``s_p = m_p' Q_p y_p`` and information ``I_p = m_p' Q_p m_p``
(``ScanModel.filters``: its noise model at its levels, its bias profiled out). One
settlement under every pass has one amplitude, and were the passes independent its
likelihood ratio over all of them would be

    T = max(0, sum_p s_p)^2 / sum_p I_p,

the passes' windows read at one place of the first pass's chainage (each pass's positions
moved by its offset), the largest over the templates. The passes are not independent:
every one ran over the same rail, so their irregularity responses at one place are
correlated and ``T`` under settlement-free line is larger than chi^2 says. Its
threshold is therefore calibrated on passes drawn over one rail: each drawn kilometre is
one irregularity (the Chinese PSD, Eq. 20, on a grid ``RAIL_SPACING`` apart), run over by
every pass at its median speed through its own transfer function, wheel delays and
acquisition filters (``passes``' formula), scaled by its own irregularity level, with
its own white sensor noise; ``T`` is formed on the drawn passes as on the record, and
the peaks ``pick`` takes from it (the highest, then the highest more than a window's
reach from every one taken) set the threshold as ``calibration.threshold`` does. The
passes are drawn perfectly lined up: the most correlated, so the threshold errs high.

The statistic adds what the passes say together where none says enough alone: a
settlement under every pass's own threshold. It is formed on the records as they are
(no detection taken out), so a peak within a window's reach of a settlement already
detected is that settlement's (its side lobes), not a new one.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ...acquisition import response
from ...irregularity import chinese_hsr_psd
from ...scenario import Scenario
from ...settlement import UniformSettlement
from ..noise import DEFAULT_IRREGULARITY_WAVELENGTHS, transfer_function
from .model import CENTRE, LEAD, Line, correlate, local_speed

__all__ = ["pass_statistics", "on_grid", "correlation", "joint_statistic", "pick", "calibrate_joint", "Rail", "RAIL_SPACING"]

RAIL_SPACING = 0.1  # m, the drawn rail's grid: 20 points on the band's shortest wave (2 m)
_RAIL_POINTS = 1 << 15  # 3.3 km of rail per draw, a kilometre and a window's reach used
_BATCH = 20  # kilometres drawn at once
_RAIL_START = 50.0  # m of drawn rail before the first sample: room for the passes' shifts


def pass_statistics(model, record, levels, offset):
    """One pass's ``(chainage (k,), s (G, k), I (G, k))`` per stretch without gaps: every
    window's settlement centre on the first pass's chainage (its smoothed positions plus
    ``offset``) and each template's correlation and information there."""
    record = record.smoothed()
    line = Line.of(record, model.n, local_speed(record.time, record.position, span=0.5))
    H, E = model.filters(*levels)
    out = []
    for a, b in line.pieces:
        bins = model.window_bins(line, a, b)
        y = jnp.asarray(line.y[a:b])
        s, info = np.empty((len(model.wavelengths), bins.size)), np.empty((len(model.wavelengths),
                                                                          bins.size))
        for bk in np.unique(bins):
            sel = bins == bk
            s[:, sel] = np.asarray(correlate(y, jnp.asarray(H[bk])))[:, sel]
            info[:, sel] = E[bk][:, None]
        out.append((line.x[a:b - model.n + 1] + LEAD + offset, s, info))
    return out


def on_grid(per_pass, step):
    """``(grid, z (P, G, grid), mu (P, G, grid))``: each pass's normalised correlation
    ``s / sqrt(I)`` and ``sqrt(I)`` on a chainage grid ``step`` m apart over every pass's
    windows (``pass_statistics`` of each); both 0 where a pass has no window."""
    lo = min(c[0] for pieces in per_pass for c, _, _ in pieces)
    hi = max(c[-1] for pieces in per_pass for c, _, _ in pieces)
    grid = lo + step * np.arange(int(math.floor((hi - lo) / step + 1e-9)) + 1)
    G = per_pass[0][0][1].shape[0]
    z, mu = np.zeros((len(per_pass), G, grid.size)), np.zeros((len(per_pass), G, grid.size))
    for p, pieces in enumerate(per_pass):
        for c, s, i in pieces:
            inside = (grid >= c[0]) & (grid <= c[-1])
            for g in range(G):
                root = np.sqrt(np.interp(grid[inside], c, i[g]))
                mu[p, g, inside] = root
                z[p, g, inside] = np.interp(grid[inside], c, s[g]) / root
    return grid, z, mu


def correlation(z):
    """(G, P, P): the passes' normalised correlations' correlation matrix per template, from
    settlement-free draws ``z`` (P, G, values)."""
    return np.einsum("pgk,qgk->gpq", z, z) / z.shape[-1]


def joint_statistic(z, mu, C):
    """``(T, template, amplitude scale)`` at each grid point: the one-sided likelihood ratio
    of one amplitude under every pass covering it, ``max(0, mu' C^-1 z)^2 / mu' C^-1 mu``
    with ``C`` (G, P, P) the passes' correlation over one rail (``correlation``), the
    largest over the templates, and that template's amplitude ``mu' C^-1 z / mu' C^-1 mu``."""
    P, G, n = z.shape
    covered = mu[:, 0, :] > 0.0
    T, amp = np.zeros((G, n)), np.zeros((G, n))
    for pattern in np.unique(covered.T, axis=0):
        at = np.all(covered.T == pattern, axis=1)
        sel = np.flatnonzero(pattern)
        if not sel.size:
            continue
        for g in range(G):
            Ci = np.linalg.inv(C[g][np.ix_(sel, sel)])
            m, zz = mu[sel, g][:, at], z[sel, g][:, at]
            num = np.einsum("pk,pq,qk->k", m, Ci, zz)
            den = np.einsum("pk,pq,qk->k", m, Ci, m)
            T[g, at] = np.where(num > 0.0, num * num / den, 0.0)
            amp[g, at] = num / den
    g = np.argmax(T, axis=0)
    k = np.arange(n)
    return T[g, k], g, amp[g, k]


def pick(grid, T, reach, floor=-math.inf):
    """Indices of the peaks of ``T`` at or above ``floor``: the highest, then the highest
    more than ``reach`` m from every one taken."""
    T = np.array(T, float)
    out = []
    while T.size:
        k = int(np.argmax(T))
        if not T[k] >= floor or T[k] == -math.inf:
            break
        out.append(k)
        T[np.abs(grid - grid[k]) < reach] = -math.inf
    return out


def _gain(model, v, kappa, psd):
    """(n_kappa,) complex: the car-body acceleration at the model's sensor per unit
    standard normal rail coefficient, at speed ``v`` (``passes.pass_rows``' G)."""
    scenario = Scenario(model.track, model.vehicle, UniformSettlement(0.0), speed=float(v),
                        contact=model.contact, x0=CENTRE - LEAD)
    H = transfer_function(scenario, modes=model.modes, sensor_offset=model.sensor_offset,
                          sensor_car=model.sensor_car)(v * kappa)
    w = np.asarray(model.vehicle.wheel_offsets(), float)
    G = np.sum(H * np.exp(2j * np.pi * kappa[:, None] * w[None, :]), axis=1)
    if model.acquisition:
        G = G * response(model.acquisition, v * kappa, model.rate)
    return G * np.sqrt(psd)


class Rail:
    """Settlement-free passes drawn over one rail: each pass's samples along a kilometre and
    a window (``x``, m from the rail's start, at its median speed) and its response there
    to a rail of standard normal coefficients (``draw``), the irregularity at its
    published level, before the pass's own level and sensor noise."""

    def __init__(self, models, speeds, wavelengths=DEFAULT_IRREGULARITY_WAVELENGTHS):
        N, dx = _RAIL_POINTS, RAIL_SPACING
        self.kappa = np.fft.rfftfreq(N, dx)
        self.band = np.flatnonzero((self.kappa >= 1.0 / wavelengths[1])
                                   & (self.kappa <= 1.0 / wavelengths[0]))
        # mm^2 m -> m^2 m, times the grid's dkappa
        psd = 1e-6 * chinese_hsr_psd(self.kappa[self.band]) / (N * dx)
        self.x, self.gains = [], []
        for model, v in zip(models, speeds):
            length = int(math.ceil(1000.0 / v * model.rate)) + model.n - 1
            x = _RAIL_START + v * np.arange(length) / model.rate
            if x[-1] >= N * dx:
                raise ValueError(f"a pass at {v:.4g} m/s runs {x[-1]:.4g} m in a drawn km's "
                                 f"windows, past the drawn rail ({N * dx:g} m)")
            self.x.append(x)
            self.gains.append(_gain(model, v, self.kappa[self.band], psd))

    def draw(self, key, size, shifts=None):
        """Per pass, (size, samples): the responses to ``size`` rails drawn with ``key``, each
        pass's samples moved along the rail by its ``shifts`` (P, size) m (its positions'
        error as a whole; None: none)."""
        N = _RAIL_POINTS
        c = np.asarray(jax.random.normal(key, (2, size, self.band.size)))
        c = c[0] - 1j * c[1]
        grid = RAIL_SPACING * np.arange(N)
        out = []
        for p, (G, x) in enumerate(zip(self.gains, self.x)):
            Z = np.zeros((size, self.kappa.size), complex)
            Z[:, self.band] = G * c
            rail = np.fft.irfft(Z, N, axis=-1) * (0.5 * N)  # Re sum Z exp(2 pi i kappa x)
            moved = [0.0] * size if shifts is None else shifts[p]
            out.append(np.stack([np.interp(x + d, grid, r) for r, d in zip(rail, moved)]))
        return out


def calibrate_joint(models, levels, speeds, alignment_std, key, *, calibration_km, reach,
                    wavelengths=DEFAULT_IRREGULARITY_WAVELENGTHS):
    """``(C, heights)``: the passes' correlation per template (``correlation``) and per
    drawn settlement-free kilometre the heights of the peaks ``pick`` takes from their
    joint statistic, the passes (their ``ScanModel``s, noise ``levels``, median ``speeds``
    m/s, each located to ``alignment_std`` m) run over one drawn rail each kilometre
    (module docstring)."""
    rail = Rail(models, speeds, wavelengths)
    filters = []
    for model, lv, v in zip(models, levels, speeds):
        H, E = model.filters(*lv)
        bk = int(model.bin_of(math.log(v)))
        filters.append((jnp.asarray(H[bk]), E[bk], model.n))
    step = min(float(v) / m.rate for m, v in zip(models, speeds))
    drawn = []  # per batch: (grid, z, mu) of every drawn km
    for start in range(0, calibration_km, _BATCH):
        size = min(_BATCH, calibration_km - start)
        key, k_rail, k_shift, k_sensor = jax.random.split(key, 4)
        shifts = np.asarray(jax.random.normal(k_shift, (len(models), size))) * np.asarray(
            alignment_std, float)[:, None]
        draws = []
        for y, x, (H, E, n), (scale, var), ks in zip(
                rail.draw(k_rail, size, shifts), rail.x, filters, levels,
                jax.random.split(k_sensor, len(models))):
            y = math.sqrt(scale) * y + math.sqrt(var) * np.asarray(jax.random.normal(ks, y.shape))
            s = np.asarray(jax.vmap(lambda yy, H=H: correlate(yy, H))(jnp.asarray(y)))
            draws.append((x[:x.size - n + 1] + LEAD, s, np.broadcast_to(E[:, None], s.shape[1:])))
        for d in range(size):
            grid, z, mu = on_grid([[(c, s[d], i)] for c, s, i in draws], step)
            inside = grid <= _RAIL_START + LEAD + 1000.0
            drawn.append((grid[inside], z[..., inside], mu[..., inside]))
    C = correlation(np.concatenate([z for _, z, _ in drawn], axis=-1))
    heights = []
    for grid, z, mu in drawn:
        T, _, _ = joint_statistic(z, mu, C)
        heights.append([float(T[k]) for k in pick(grid, T, reach)])
    return C, heights
