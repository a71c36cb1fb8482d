"""Repeated passes over one track: the noise model of their records together.

Passes of one line days apart (other speeds, other trains, other filters) all run over
the same rail irregularity, so the largest term of their noise, the car-body response to
it, repeats from pass to pass: treated as independent, K passes tell ``sqrt(K)`` times
more than one, which they do not. Written over wavenumbers ``kappa`` (1/m) of the
irregularity ``z(x) = sum a cos(2 pi kappa x) + b sin(2 pi kappa x)``, ``a, b`` of
variance ``S_x(kappa) dkappa`` (paper Eq. 20, one-sided), the response of channel ``c``
of pass ``p`` at time ``t`` is, to the modelled accuracy (``noise``: the model
linearised standing on the unsettled track),

    a_pc(t) = Re sum_kappa G_pc(kappa) exp(2 pi i kappa x_p(t)) (a - i b),
    G_pc(kappa) = F_p(v_p kappa) sum_j H_cj(v_p kappa) exp(2 pi i kappa w_j),

``x_p(t)`` the pass's leading wheelset (its smoothed positions' motion), ``w_j`` each
wheel's offset from it, ``H_cj`` the car-body transfer function at the channel's sensor
(``noise.transfer_function``) at the pass's mean speed ``v_p`` (one linearisation for the passes of one vehicle and
sensor), ``F_p`` the frequency
response of its acquisition's filters. Every sample of every pass is then a row of
``F[(p, c, i), kappa] = G_pc exp(2 pi i kappa x_p(t_i)) sqrt(S_x dkappa)``, and their
covariance is ``R = Re(F F^H)``. For one pass at constant speed this is the single
record's model (``noise.irregularity_response_psd`` on its frequency grid ``f = v
kappa``); for two it correlates the passes where they ran over the same rail.

A pass towards decreasing chainage ``X`` runs forwards in its mirror ``x = mirror - X``
(``Experiment.mirror``), over the rail ``z(mirror - x)``: every wave runs the other way
under it, and since ``Re(c e^{-i w t})`` answers ``Re(c conj(H) e^{-i w t})``, its rows
are ``conj(G_pc) exp(2 pi i kappa X_p(t_i)) sqrt(S_x dkappa)`` in its chainage: passes
in opposite directions correlate where they ran over the same rail, as passes in one do.

How well the passes are aligned enters as well: a pass whose positions are off by a
constant ``delta_p ~ N(0, s_p^2)`` (its smoothed positions' standard deviation,
``Record.position_std``) sees ``z(x + delta_p)``, and averaged over the offsets each
cross-pass term carries ``exp(-2 pi^2 kappa^2 (s_p^2 + s_q^2))``: passes a metre apart
share the long waves and not the short ones. That is still a covariance (of the
mixture over the offsets), so ``R`` stays positive semi-definite.

One noise model over all passes' values (pass after pass, channel after channel
within): one irregularity level (one track), one sensor noise level (one kind of
accelerometer), the bias and drift each pass's own (``bias.pass_basis``).

What it leaves out: each pass's speed changes within the record in the transfer
function (its mean speed serves; the positions carry the rest), and a settlement grown
between passes (the network's business).
"""

from __future__ import annotations

import math

import numpy as np

from ..acquisition import response
from ..irregularity import chinese_hsr_psd
from .bias import pass_basis
from .noise import DEFAULT_IRREGULARITY_WAVELENGTHS, DEFAULT_N_FREQ, NoiseModel, transfer_function

__all__ = ["shared_noise_model", "pass_rows", "pass_transfer", "wavenumbers"]


def wavenumbers(wavelengths=DEFAULT_IRREGULARITY_WAVELENGTHS, n: int = DEFAULT_N_FREQ):
    """``(kappa, dkappa)``: ``n`` wavenumbers (1/m) at the midpoints of equal steps over the
    band of ``wavelengths`` (m)."""
    lo, hi = (float(w) for w in wavelengths)
    if not 0.0 < lo < hi:
        raise ValueError(f"wavelengths must be 0 < shortest < longest (m); got {wavelengths!r}")
    dk = (1.0 / lo - 1.0 / hi) / n
    return 1.0 / hi + dk * (np.arange(n) + 0.5), dk


def pass_rows(exp, kappa, dk, *, transfer=None):
    """(values, n_kappa) complex: the rows ``F`` of one ``Experiment``'s samples, channel after
    channel (module docstring), the irregularity at its published level; ``transfer``: its
    ``noise.transfer_function`` when already made."""
    if transfer is None:
        transfer = pass_transfer(exp)
    lo, hi = exp.speed_range
    v = 0.5 * (lo + hi)
    H = transfer(v * kappa)
    if H.ndim == 2:  # one channel
        H = H[:, None, :]
    w = np.asarray(exp.vehicle.wheel_offsets(), float)
    G = np.sum(H * np.exp(2j * np.pi * kappa[:, None] * w[None, :])[:, None, :], axis=2)
    if exp.filters:
        G = G * response(exp.filters, v * kappa, exp.rate)[:, None]
    G = G * np.sqrt(1e-6 * chinese_hsr_psd(kappa) * dk)[:, None]  # mm^2 m -> m^2 m
    if exp.mirror is not None:
        # the pass meets the rail z(mirror - x): each wave runs the other way under it, and
        # Re(c e^{-i w t}) answers Re(c conj(H) e^{-i w t}) (module docstring)
        G = np.conj(G)
    x = np.asarray(exp.chainage(exp.position_at(np.asarray(exp.record.elapsed))), float)
    phase = np.exp(2j * np.pi * x[:, None] * kappa[None, :])  # (n, n_kappa)
    return (G.T[:, None, :] * phase[None, :, :]).reshape(-1, kappa.size)


def pass_transfer(exp):
    """The ``noise.transfer_function`` of an ``Experiment``: its vehicle linearised standing
    on the unsettled track at its start, read at its sensor."""
    from ..scenario import Scenario
    from ..settlement import UniformSettlement

    lo, hi = exp.speed_range
    scenario = Scenario(exp.track, exp.vehicle, UniformSettlement(0.0), speed=0.5 * (lo + hi),
                        contact=exp.contact, x0=exp.x0)
    return transfer_function(scenario, modes=exp.modes, sensor_offset=exp.sensor_offset,
                             sensor_car=exp.sensor_car)


def _alignment_std(exp) -> float:
    """m, how far a pass's positions may be off as a whole: the RMS of its smoothed
    positions' standard deviation over the record (0 without positions: then the start
    and speed were given, and are taken as they were given)."""
    rec = exp.record
    if rec.position is None:
        return 0.0
    return float(np.sqrt(np.mean(np.square(rec.position_std(rec.time)))))


def shared_noise_model(passes, *, wavelengths=DEFAULT_IRREGULARITY_WAVELENGTHS,
                       n_freq: int = DEFAULT_N_FREQ, alignment_std=None,
                       transfers=None) -> NoiseModel:
    """The noise model of several ``Experiment``'s records over one irregularity (module
    docstring): over their values one pass after the other, hyperparameters at 1 and 0
    (``NoiseModel.estimate`` on the passes' residuals, one after the other).
    ``alignment_std`` (m, one per pass): how far each pass's positions may be off as a
    whole; by default its smoothed positions' standard deviation. ``transfers``: each
    pass's ``noise.transfer_function`` when already made (None: made here, one for the
    passes of one vehicle and sensor)."""
    passes = tuple(passes)
    if not passes:
        raise ValueError("passes: at least one Experiment is needed")
    for k, e in enumerate(passes):
        if e.band is not None:
            raise ValueError(f"pass {k + 1}: the correlated noise model whitens the full record "
                             "and does not combine with a band-pass (band): use noise='white'")
    counts = {e.bias_count for e in passes}
    if len(counts) != 1:
        raise ValueError("passes: every pass needs the same bias model (bias); got "
                         f"{sorted(e.bias for e in passes)}")
    if alignment_std is None:
        alignment_std = [_alignment_std(e) for e in passes]
    alignment_std = [float(s) for s in alignment_std]
    if len(alignment_std) != len(passes) or not all(math.isfinite(s) and s >= 0
                                                    for s in alignment_std):
        raise ValueError(f"alignment_std: one finite value >= 0 m per pass ({len(passes)}); "
                         f"got {alignment_std!r}")
    kappa, dk = wavenumbers(wavelengths, n_freq)
    if transfers is not None and len(transfers) != len(passes):
        raise ValueError(f"transfers: one per pass ({len(passes)}); got {len(transfers)}")
    made: list = []  # (experiment, transfer): passes of one train and sensor share one
    rows = []
    for k, e in enumerate(passes):
        transfer = None if transfers is None else transfers[k]
        if transfer is None:
            transfer = next((tr for f, tr in made if _same_sensor(f, e)), None)
        if transfer is None:
            transfer = pass_transfer(e)
            made.append((e, transfer))
        rows.append(pass_rows(e, kappa, dk, transfer=transfer))
    # the mixture over each pass's offset: a common part attenuated by exp(-2 pi^2 k^2 s^2)
    # per pass, and each pass's own remainder on its diagonal block
    att = [np.exp(-2.0 * np.pi**2 * kappa**2 * s**2) for s in alignment_std]
    common = np.concatenate([F * a for F, a in zip(rows, att)])
    R = _real_gram(common)
    sizes = tuple(F.shape[0] for F in rows)
    start = np.concatenate([[0], np.cumsum(sizes)])
    for F, a, i, j in zip(rows, att, start[:-1], start[1:]):
        if np.any(a < 1.0):
            R[i:j, i:j] += _real_gram(F * np.sqrt(1.0 - a**2))
    count = counts.pop()
    basis = (pass_basis([e.record.elapsed for e in passes], count,
                        [e.channels for e in passes]) if count else None)
    info = {"psd": "Chinese high-speed ballastless, vertical (paper Eq. 20)",
            "wavelengths_m": [float(w) for w in wavelengths],
            "shared_irregularity": {
                "passes": len(passes), "values": list(sizes),
                "alignment_std_m": alignment_std,
                "speeds_m_s": [float(0.5 * sum(e.speed_range)) for e in passes],
                "description": "every pass over the same rail irregularity: one irregularity "
                               "level and one sensor noise level for all passes, their "
                               "responses correlated where they ran over the same rail"}}
    return NoiseModel.from_covariance(0.5 * (R + R.T), basis, bias=count, info=info,
                                      pass_sizes=sizes)


def _real_gram(F):
    """Re(F F^H) as two real products."""
    return F.real @ F.real.T + F.imag @ F.imag.T


def _same_sensor(a, b) -> bool:
    """Whether two experiments share one transfer function: the same vehicle, track, modes,
    contact law, sensor and car (the model is linearised standing on the unsettled track,
    at the first such pass's start: a start some slabs on changes it by parts in 1e4)."""
    import jax

    if (a.modes, a.sensor_car, a.sensor_offset) != (b.modes, b.sensor_car, b.sensor_offset):
        return False
    for x, y in ((a.vehicle, b.vehicle), (a.track, b.track), (a.contact, b.contact)):
        lx, tx = jax.tree_util.tree_flatten(x)
        ly, ty = jax.tree_util.tree_flatten(y)
        if tx != ty or not all(np.array_equal(np.asarray(p), np.asarray(q))
                               for p, q in zip(lx, ly)):
            return False
    return True
