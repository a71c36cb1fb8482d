"""The acquisition's filters: Butterworth's closed-form magnitude, and the FFT filtering
against the filters' own difference equations run sample by sample."""

import math

import numpy as np
import pytest

from jaxtrack.acquisition import Filter, apply, parse_filter, response

RATE = 500.0


def _difference_equation(filt, x, rate):
    """``x`` through the bilinear-transformed Butterworth filter as a recorder runs it: a
    cascade of first-order sections (complex poles and zeros), one sample at a time."""
    N = filt.order
    k = np.arange(1, N + 1)
    wc = 2.0 * rate * math.tan(math.pi * filt.cutoff_hz / rate)
    poles = wc * np.exp(1j * np.pi * (2 * k + N - 1) / (2 * N))
    zp = (1 + poles / (2 * rate)) / (1 - poles / (2 * rate))
    zero = -1.0 if filt.kind == "lowpass" else 1.0
    z_ref = 1.0 if filt.kind == "lowpass" else -1.0  # where the gain is 1: DC or Nyquist
    gain = np.prod((1 - zp / z_ref) / (1 - zero / z_ref))
    y = x.astype(complex)
    for p in zp:
        out, prev_x, prev_y = np.empty_like(y), 0.0, 0.0
        for i, xi in enumerate(y):
            prev_y = xi - zero * prev_x + p * prev_y
            out[i], prev_x = prev_y, xi
        y = out
    return np.real(gain * y)


def test_the_magnitude_is_butterworth_s_with_the_cutoff_prewarped():
    f = np.linspace(0.0, 0.5 * RATE * 0.999, 400)
    for kind, fc, order in (("lowpass", 100.0, 4), ("highpass", 0.5, 2), ("lowpass", 20.0, 1)):
        ratio = np.tan(np.pi * f / RATE) / math.tan(math.pi * fc / RATE)
        expected = 1.0 / (1.0 + ratio ** (2 * order)) if kind == "lowpass" else \
            ratio ** (2 * order) / (1.0 + ratio ** (2 * order))
        got = np.abs(response([Filter(kind, fc, order)], f, RATE)) ** 2
        np.testing.assert_allclose(got, expected, atol=1e-12)
        at = np.abs(response([Filter(kind, fc, order)], [fc], RATE))[0]
        assert at == pytest.approx(1.0 / math.sqrt(2.0), rel=1e-12)  # -3 dB at the cutoff
    both = response([Filter("highpass", 0.5), Filter("lowpass", 100.0, 4, "zero")], f, RATE)
    np.testing.assert_allclose(both, response([Filter("highpass", 0.5)], f, RATE)
                               * np.abs(response([Filter("lowpass", 100.0, 4)], f, RATE)) ** 2)


def test_fft_filtering_is_the_difference_equation_run_sample_by_sample():
    rng = np.random.default_rng(0)
    x = rng.normal(size=1500)
    x[:50] = 0.0  # any series, taken as zero before its first sample
    for filt in (Filter("highpass", 0.5, 2), Filter("lowpass", 100.0, 4), Filter("lowpass", 30.0, 1),
                 Filter("highpass", 5.0, 3)):
        np.testing.assert_allclose(apply([filt], x, RATE), _difference_equation(filt, x, RATE),
                                   atol=1e-9 * np.abs(x).max())
    chain = [Filter("highpass", 0.5, 2), Filter("lowpass", 100.0, 4)]
    one_by_one = _difference_equation(chain[1], _difference_equation(chain[0], x, RATE), RATE)
    np.testing.assert_allclose(apply(chain, x, RATE), one_by_one, atol=1e-9)
    # zero phase: forwards, then backwards over a series that has died out at its end
    y = np.concatenate([x, np.zeros(3000)])
    lp = Filter("lowpass", 40.0, 4, "zero")
    causal = Filter("lowpass", 40.0, 4)
    twice = _difference_equation(causal, _difference_equation(causal, y, RATE)[::-1], RATE)[::-1]
    np.testing.assert_allclose(apply([lp], x, RATE), twice[:x.size], atol=1e-9)


def test_a_causal_low_pass_delays_a_settlement_s_bump_and_zero_phase_does_not():
    """A causal filter moves a pulse's centroid by its group delay at 0 Hz, for a
    Butterworth low-pass sum_k sin((2k - 1) pi / 2N) / w_c (w_c prewarped: the bilinear
    transform keeps delays at 0 Hz): 3.6 ms for 4th order at 100 Hz, 0.35 m at 97 m/s, more
    than a centre's tolerance; zero phase moves it by nothing."""
    t = np.arange(2000) / RATE
    bump = np.exp(-0.5 * ((t - 1.0) / 0.05) ** 2)
    wc = 2.0 * RATE * math.tan(math.pi * 100.0 / RATE)
    tau = sum(math.sin((2 * k - 1) * math.pi / 8) for k in range(1, 5)) / wc
    assert 3.5e-3 < tau < 3.7e-3
    for phase, delay in (("causal", tau), ("zero", 0.0)):
        out = apply([Filter("lowpass", 100.0, 4, phase)], bump, RATE)
        shift = (t @ out) / out.sum() - (t @ bump) / bump.sum()
        assert shift == pytest.approx(delay, abs=1e-7), phase


def test_bad_filters_are_refused_with_what_is_allowed():
    for spec, match in (("bandpass:1", "kind must be one of highpass, lowpass"),
                        ("lowpass:-3", r"cutoff_hz must lie in \(0, inf\)"),
                        ("lowpass:100:0", r"order must be a whole number in \[1, 10\]"),
                        ("lowpass:100:2:acausal", "phase must be one of causal, zero"),
                        ("lowpass", "KIND:CUTOFF_HZ"), ("lowpass:abc", "cutoff must be a number")):
        with pytest.raises(ValueError, match=match):
            parse_filter(spec)
    with pytest.raises(ValueError, match="below the record's Nyquist frequency 250 Hz"):
        response([Filter("lowpass", 300.0)], [1.0], RATE)
    assert parse_filter("lowpass:100:4:zero") == Filter("lowpass", 100.0, 4, "zero")
    assert parse_filter("highpass:0.5") == Filter("highpass", 0.5, 2, "causal")
