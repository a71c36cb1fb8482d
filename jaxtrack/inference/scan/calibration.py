"""The scan's threshold: detection statistics of settlement-free records drawn from the
line's noise model, and the peak height they exceed a given number of times per km."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from .detection import Detection, same
from .model import statistic

if TYPE_CHECKING:
    from .model import Line, ScanModel

__all__ = ["calibrate", "threshold", "exceedance", "DEFAULT_FALSE_ALARM_RATE",
           "DEFAULT_CALIBRATION_KM"]

DEFAULT_FALSE_ALARM_RATE = 0.05  # false detections per km of settlement-free line
DEFAULT_CALIBRATION_KM = 400  # km of settlement-free records drawn to set the threshold


def calibrate(model: ScanModel, line: Line, levels, key, error, *, calibration_km,
              false_alarm_rate):
    """Detection statistics per settlement-free km, from Gaussian records drawn from the
    noise model at ``levels`` at each speed bin (kilometres in proportion to the line's
    windows in the bin), detected as the scan detects (greedy, templates taken out,
    ``same``): every detection down to the raw per-km maxima's would-be threshold, and at
    least each km's highest peak. The side-lobe rule (``same``) takes that would-be
    threshold for the threshold, which is at least as high: the calibration merges a little
    less than the scan, so the threshold errs high (fewer false alarms). Every detection's
    leftover is taken as ``error``: the scan's for a converged fit."""
    scale, sensor_var = levels
    n, rate, n_bins = model.n, model.rate, model.n_bins
    H, E = model.filters(scale, sensor_var)
    share = np.bincount(np.concatenate([model.window_bins(line, a, b) for a, b in line.pieces]),
                        minlength=n_bins).astype(float)
    per_bin = np.floor(calibration_km * share / share.sum()).astype(int)
    rest = calibration_km - per_bin.sum()
    per_bin[np.argsort(-(calibration_km * share / share.sum() - per_bin))[:rest]] += 1
    draws = []  # (bin, records)
    for bk in np.flatnonzero(per_bin):
        f, df, S = model.spectra[bk]
        length = int(math.ceil(1000.0 / model.speeds[bk] * rate)) + n - 1
        size = 1 << int(math.ceil(math.log2(2 * length)))
        eig = scale * circulant_eigenvalues(f, df, S, rate, size) + sensor_var
        Hb, Eb = jnp.asarray(H[bk]), jnp.asarray(E[bk])
        for start in range(0, int(per_bin[bk]), 20):
            key, sub = jax.random.split(key)
            ys = gaussian_records(sub, eig, min(20, int(per_bin[bk]) - start), length)
            stats = jax.vmap(lambda yy, Hb=Hb, Eb=Eb: statistic(yy, Hb, Eb)[0])(ys)
            draws.extend((bk, np.asarray(yy), float(jnp.max(st_)))
                         for yy, st_ in zip(ys, stats))
    tops = [[m] for _, _, m in draws]
    floor = threshold(tops, false_alarm_rate)
    heights = []
    for bk, yy, top in draws:
        if top < floor:
            heights.append([top])
            continue
        st_, which_, amp_ = model.evaluate(yy, np.full(yy.size, bk), H, E, 0, yy.size - n + 1)
        heights.append(greedy_heights(yy, st_, which_, amp_, model.M[bk], floor,
                                      spacing=model.speeds[bk] / rate, reach=model.reach,
                                      wavelengths=model.wavelengths,
                                      local=lambda r, s0, s1, bk=bk: model.evaluate(
                                          r, np.full(r.size, bk), H, E, s0, s1),
                                      error=error))
    return heights


def greedy_heights(y, st, which, amp, M, floor, *, spacing, reach, wavelengths, local, error):
    """Statistics of the detections the scan's greedy procedure (its scaled templates taken
    out, each detection's leftover taken as ``error``: the scan's) makes on the calibration
    record ``y`` down to ``floor`` (which stands for the threshold); ``local(res, s0, s1)``
    evaluates windows s0..s1-1 of a residual. Positions: ``spacing`` m per sample."""
    n = M.shape[-1]
    res, st, which, amp = y.copy(), st.copy(), which.copy(), amp.copy()
    found = []
    for _ in range(100):
        k = int(np.argmax(st))
        if st[k] < floor:
            break
        det = Detection(k * spacing, 0.0, float(wavelengths[which[k]]), float(st[k]), error)
        if not any(same(d, det, reach, floor) for d in found):
            found.append(det)
        res[k:k + n] -= amp[k] * M[which[k]]
        s0, s1 = max(0, k - n + 1), min(st.size, k + n)
        st[s0:s1], which[s0:s1], amp[s0:s1] = local(res, s0, s1)
    return [d.statistic for d in found]


def gaussian_records(key, eigenvalues, n_records, length):
    """``n_records`` stationary Gaussian series of ``length`` samples whose covariance is the
    circulant one with ``eigenvalues`` (its FFT; nonnegative): two records per complex
    draw, its real and imaginary parts."""
    m = eigenvalues.size
    half = -(-n_records // 2)
    z = jax.random.normal(key, (half, 2, m))
    spec = jnp.sqrt(jnp.asarray(eigenvalues) / m) * (z[:, 0] + 1j * z[:, 1])
    out = jnp.fft.fft(spec, axis=-1)[:, :length]
    return jnp.concatenate([out.real, out.imag])[:n_records]


def circulant_eigenvalues(f, df, S, rate, size):
    """The eigenvalues of a ``size``-sample circulant covariance whose spectrum is the
    one-sided PSD ``S`` at ``f`` (Hz, spacing ``df``): its lags are the autocovariance
    folded with period size / rate (nonnegative by construction, unlike a circulant embedding
    of the band-limited autocovariance itself, whose slow sinc tails make it indefinite)."""
    fj = np.abs(np.fft.fftfreq(size, 1.0 / rate))
    inside = (fj >= f[0] - 0.5 * df) & (fj <= f[-1] + 0.5 * df)
    return np.where(inside, 0.5 * rate * np.interp(fj, f, S), 0.0)


def threshold(heights_per_km, rate):
    """The peak height exceeded ``rate`` times per km of the calibration records: the
    (k+1)-th highest of their peaks, k = rate x their kilometres."""
    heights = np.sort(np.concatenate([np.asarray(h, float) for h in heights_per_km]))[::-1]
    k = int(math.floor(rate * len(heights_per_km)))
    if k < 1:
        raise ValueError(f"false_alarm_rate: {rate:g} per km needs more than "
                         f"{len(heights_per_km)} km of calibration records (calibration_km "
                         f">= {math.ceil(1.0 / rate)})")
    if k >= heights.size:
        raise ValueError(f"the calibration records hold {heights.size} peaks, too few for "
                         f"{rate:g} false alarms per km over {len(heights_per_km)} km")
    return float(heights[k])


def exceedance(heights_per_km, value):
    """Share of settlement-free kilometres with a peak >= ``value`` (at least 1 / their count)."""
    hits = sum(1 for h in heights_per_km if h and max(h) >= value)
    return max(hits, 1) / len(heights_per_km)
