"""Ride metrics of a car-body acceleration record, as the standards define them.

Every function takes a record sampled every ``dt`` seconds with time along the
first axis, ``(nt,)`` or ``(nt, k)``, returns one value per column, and is
differentiable in the record (FFTs and fixed frequency weightings only, so
``grad``, ``jacfwd`` and ``vmap`` apply as to any array function).

* ``band_pass``: the filtering applied to car-body acceleration before its
  maximum is compared with a limit. ``FILTERS`` holds the bands:
  ``"en14363"``, 0.4-10 Hz, the band of the car-body accelerations of
  EN 14363 / UIC 518 (ride characteristics); ``"gb5599"``, 0.5-40 Hz, the
  frequency range of GB/T 5599's ride index. The Chinese 1.3 m/s^2 design
  limit (TB 10621) does not prescribe a filter in the text we could check,
  so the band is a parameter everywhere; the limit maps default to the
  unfiltered value, the larger one for these records.
  The filter is zero-phase with the magnitude of an order-``order``
  Butterworth high-pass times low-pass, applied by FFT on a zero-padded copy
  (no wrap-around).
* ``sperling_index``: Sperling's ride index W (GB/T 5599-2019, Appendix E;
  UIC 513's Wz is the same formula): W = 7.08 (A^3 F(f) / f)^(1/10) for
  each spectral line of amplitude A (in g) at f (Hz), combined as
  (sum W_i^10)^(1/10) over 0.5-40 Hz; F is the vertical or lateral
  frequency correction. The spectrum is the record's own (one FFT, the mean
  removed), so a record not a whole number of periods leaks; GB/T 5599-2019
  evaluates 5 s segments, and shorter records give larger indices.
* ``weighted_rms``: the ISO 2631-1 frequency-weighted r.m.s. acceleration with
  the vertical weighting Wk (band limits 0.4 and 100 Hz, Sec. A.2 of the
  standard), by Parseval over the record's spectrum.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from ._pytree import check_range

__all__ = ["FILTERS", "band_pass", "sperling_index", "sperling_weighting", "weighted_rms",
           "wk_weighting"]

FILTERS = {"en14363": (0.4, 10.0), "gb5599": (0.5, 40.0)}  # Hz
FILTER_ORDER = 4
SPERLING_BAND = (0.5, 40.0)  # Hz, GB/T 5599 evaluation range
G = 9.81  # m/s^2, the g in which Sperling's A is expressed


def _resolve_band(band):
    if isinstance(band, str):
        if band not in FILTERS:
            raise ValueError(f"band must be one of {', '.join(FILTERS)} or (low, high) in Hz; "
                             f"got {band!r}")
        return FILTERS[band]
    lo, hi = (float(v) for v in band)
    check_range("band[0]", lo, 0.0, unit="Hz")
    check_range("band[1]", hi, lo, lo_open=True, unit="Hz")
    return lo, hi


def _check_record(acc, dt):
    check_range("dt", dt, 0.0, lo_open=True, unit="s")
    if jnp.ndim(acc) < 1 or jnp.shape(acc)[0] < 4:
        raise ValueError(f"acc must have at least 4 samples along its first axis; got shape "
                         f"{jnp.shape(acc)}")


def _along_first(weights, spectrum):
    return jnp.reshape(weights, weights.shape + (1,) * (spectrum.ndim - 1)) * spectrum


def band_pass(acc, dt, band="en14363", order=FILTER_ORDER):
    """``acc`` (nt, ...) m/s^2 filtered to ``band`` (a ``FILTERS`` name or (low, high) Hz).

    Zero-phase: the gain is |H_hp(f) H_lp(f)| of order-``order`` Butterworth
    filters, the phase zero. A low edge of 0 means low-pass only.
    """
    _check_record(acc, dt)
    lo, hi = _resolve_band(band)
    check_range("order", order, 1)
    nyquist = 0.5 / dt
    check_range("band[1]", hi, 0.0, nyquist, lo_open=True, unit="Hz (the Nyquist frequency)")
    acc = jnp.asarray(acc)
    nt = acc.shape[0]
    n = 2 * nt  # zero padding: the filtered record does not wrap around
    f = np.fft.rfftfreq(n, dt)
    gain = 1.0 / np.sqrt(1.0 + (f / hi) ** (2 * order))
    if lo > 0:
        r = f / lo
        gain = gain * r**order / np.sqrt(1.0 + r ** (2 * order))
    spectrum = jnp.fft.rfft(acc, n=n, axis=0)
    return jnp.fft.irfft(_along_first(jnp.asarray(gain), spectrum), n=n, axis=0)[:nt]


def _amplitude_spectrum(acc, dt):
    """One-sided amplitude A_k (same unit as acc) and frequency f_k (Hz), mean removed."""
    acc = jnp.asarray(acc)
    nt = acc.shape[0]
    x = jnp.fft.rfft(acc - jnp.mean(acc, axis=0), axis=0)
    f = np.fft.rfftfreq(nt, dt)
    scale = np.full(f.size, 2.0 / nt)
    scale[0] = 1.0 / nt
    if nt % 2 == 0:
        scale[-1] = 1.0 / nt
    power = (x.real**2 + x.imag**2)  # |X|^2: smooth at 0, unlike |X|
    return _along_first(jnp.asarray(scale**2), power), f


def sperling_weighting(f, direction="vertical"):
    """Sperling's frequency correction F(f) (GB/T 5599), zero outside 0.5-40 Hz."""
    f = np.asarray(f, dtype=float)
    if direction == "vertical":
        knee, low, high, top = 5.9, 0.325, 400.0, 20.0
    elif direction == "lateral":
        knee, low, high, top = 5.4, 0.8, 650.0, 26.0
    else:
        raise ValueError(f"direction must be 'vertical' or 'lateral'; got {direction!r}")
    safe = np.maximum(f, SPERLING_BAND[0])
    F = np.where(f < knee, low * f**2, np.where(f < top, high / safe**2, 1.0))
    inside = (f >= SPERLING_BAND[0]) & (f <= SPERLING_BAND[1])
    return np.where(inside, F, 0.0)


def sperling_index(acc, dt, direction="vertical"):
    """Sperling's ride index W of ``acc`` (nt, ...) m/s^2 sampled every ``dt`` s: (...)."""
    _check_record(acc, dt)
    amp2, f = _amplitude_spectrum(acc, dt)
    F = sperling_weighting(f, direction)
    w = F / np.maximum(f, SPERLING_BAND[0])  # F is zero below the band, so is w
    # W^10 = 7.08^10 * sum A^3 F / f, with A in g; A^3 = (A^2)^1.5 keeps the gradient finite
    a3 = jnp.power(amp2 / G**2, 1.5)
    total = jnp.sum(_along_first(jnp.asarray(w), a3), axis=0)
    safe = jnp.where(total > 0, total, 1.0)
    return jnp.where(total > 0, 7.08 * safe**0.1, 0.0)


def wk_weighting(f):
    """|Wk(f)|, ISO 2631-1's vertical weighting (band-limited), as a function of f (Hz)."""
    s = 2j * np.pi * np.asarray(f, dtype=float)
    w1, w2, w3, w4, w5, w6 = (2 * np.pi * x for x in (0.4, 100.0, 12.5, 12.5, 2.37, 3.35))
    q = 1.0 / math.sqrt(2.0)
    q4, q5, q6 = 0.63, 0.91, 0.91
    high_pass = s**2 / (s**2 + w1 * s / q + w1**2)
    low_pass = w2**2 / (s**2 + w2 * s / q + w2**2)
    transition = (1 + s / w3) / (1 + s / (w4 * q4) + (s / w4) ** 2)
    step = (s**2 + w5 * s / q5 + w5**2) / (s**2 + w6 * s / q6 + w6**2)
    return np.abs(high_pass * low_pass * transition * step)


def weighted_rms(acc, dt):
    """ISO 2631-1 Wk-weighted r.m.s. of ``acc`` (nt, ...) m/s^2 sampled every ``dt`` s: (...)."""
    _check_record(acc, dt)
    amp2, f = _amplitude_spectrum(acc, dt)
    # a sine of amplitude A has mean square A^2 / 2 (the DC and Nyquist lines: A^2)
    half = np.full(f.size, 0.5)
    half[0] = 1.0
    if jnp.shape(acc)[0] % 2 == 0:
        half[-1] = 1.0
    ms = jnp.sum(_along_first(jnp.asarray(half * wk_weighting(f) ** 2), amp2), axis=0)
    safe = jnp.where(ms > 0, ms, 1.0)
    return jnp.where(ms > 0, jnp.sqrt(safe), 0.0)
