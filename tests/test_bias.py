"""The accelerometer's bias as a nuisance: profiled out exactly, estimated with an honest std.

Pure numpy on a toy noise model (no compiled programs): the identities that the fit and the
scan rely on, and the bias estimate's covariance against Monte Carlo.
"""

import dataclasses

import numpy as np
import pytest

from jaxtrack.inference.bias import (
    BIAS_MODELS,
    bias_basis,
    bias_count,
    complement,
    estimate,
    project,
)
from jaxtrack.inference.noise import NoiseModel

RATE = 500.0


def _spectrum():
    """A band-limited (0.5-40 Hz), 1 Hz-peaked spectrum, as the car body's response has."""
    f = np.linspace(0.5, 40.0, 2000)
    return f, f[1] - f[0], 1e-3 / (1.0 + ((f - 1.1) / 0.6) ** 2)


def _models(n=300, scale=1.7, sensor_std=0.004):
    t = np.arange(n) / RATE
    full = NoiseModel.from_spectrum(t, *_spectrum())
    profiled = NoiseModel.from_spectrum(t, *_spectrum(), bias=2)
    levels = dict(irregularity_scale=scale, sensor_std=sensor_std)
    return t, dataclasses.replace(full, **levels), dataclasses.replace(profiled, **levels)


def test_the_basis_spans_a_bias_and_a_drift_and_the_complement_is_orthogonal():
    t = np.sort(np.random.default_rng(0).uniform(0.0, 1.3, 97))  # any sampling
    B = bias_basis(t, 2)
    np.testing.assert_allclose(B.T @ B, np.eye(2), atol=1e-12)
    line = 0.3 - 0.8 * t
    np.testing.assert_allclose(project(B, line), 0.0, atol=1e-12)
    np.testing.assert_allclose(project(bias_basis(t, 1), 0.3 + 0 * t), 0.0, atol=1e-12)
    assert np.max(np.abs(project(bias_basis(t, 1), line))) > 0.1  # a drift is not a bias
    N = complement(B)
    assert N.shape == (97, 95)
    np.testing.assert_allclose(N.T @ N, np.eye(95), atol=1e-12)
    np.testing.assert_allclose(N.T @ B, 0.0, atol=1e-12)
    assert [bias_count(b) for b in BIAS_MODELS] == [0, 1, 2]
    with pytest.raises(ValueError, match="bias must be one of none, constant, drift"):
        bias_count("linear")


def test_the_restricted_noise_model_is_generalised_least_squares_with_the_bias_profiled():
    """|whiten(r)|^2 on the complement equals r' (S^-1 - S^-1 B (B' S^-1 B)^-1 B' S^-1) r from
    the full covariance S, and neither it nor the estimated levels see a bias and drift."""
    t, full, profiled = _models()
    S = full.covariance()
    Si = np.linalg.inv(S)
    B = bias_basis(t, 2)
    Q = Si - Si @ B @ np.linalg.solve(B.T @ Si @ B, B.T @ Si)
    r = np.random.default_rng(1).multivariate_normal(np.zeros(t.size), S)
    w = np.asarray(profiled.whiten(r))
    assert w.shape == (t.size - 2,)
    np.testing.assert_allclose(w @ w, r @ Q @ r, rtol=1e-8)
    shifted = r + 9.80665 + 0.05 - 0.04 * t  # a DC-coupled sensor's 1 g, a bias, a drift
    np.testing.assert_allclose(np.asarray(profiled.whiten(shifted)), w, atol=1e-9 * np.abs(w).max())
    a, b = profiled.estimate(r), profiled.estimate(shifted)
    assert a.irregularity_scale == pytest.approx(b.irregularity_scale, rel=1e-6)
    assert a.sensor_std == pytest.approx(b.sensor_std, rel=1e-6)
    assert full.estimate(r).irregularity_scale != pytest.approx(
        full.estimate(shifted).irregularity_scale, rel=1e-2)  # without profiling it does


def test_the_bias_estimate_and_its_std_match_monte_carlo_with_a_fitted_model():
    """A model linear in three parameters fitted by GLS with the bias profiled, on draws
    of correlated noise: the estimated bias and drift are unbiased and their stated std
    (the fitted parameters' own uncertainty included) is the spread of 3000 draws."""
    t, full, profiled = _models()
    rng = np.random.default_rng(2)
    # settlement-like columns: a damped 1.3 Hz bounce, its phase and a slower pitch
    J = np.stack([np.exp(-2.0 * t) * np.sin(2 * np.pi * 1.3 * t),
                  np.exp(-2.0 * t) * np.cos(2 * np.pi * 1.3 * t),
                  np.sin(2 * np.pi * 0.7 * t) * t], axis=1)
    theta, bias, drift = np.array([0.2, -0.1, 0.3]), 0.05, -0.04
    SB, precision = profiled.bias_operators()
    QJ = precision(J)
    cov = np.linalg.inv(J.T @ QJ)
    draws = rng.multivariate_normal(np.zeros(t.size), full.covariance(), size=3000)
    out = []
    for e in draws:
        y = J @ theta + bias + drift * (t - t.mean()) + e
        fitted = cov @ (QJ.T @ y)  # GLS with the bias profiled
        out.append(estimate(t, J @ fitted - y, 2, sigma_B=SB, precision=precision,
                            jacobian=J, cov=cov))
    b = np.array([o["bias_m_s2"] for o in out])
    d = np.array([o["drift_m_s3"] for o in out])
    sb, sd = out[0]["bias_m_s2_std"], out[0]["drift_m_s3_std"]
    assert abs(b.mean() - bias) < 4 * sb / np.sqrt(b.size)
    assert abs(d.mean() - drift) < 4 * sd / np.sqrt(d.size)
    assert b.std() == pytest.approx(sb, rel=0.06)
    assert d.std() == pytest.approx(sd, rel=0.06)
    # the fitted parameters' share is not negligible here: taken as known, the std is off
    known = estimate(t, J @ theta - (J @ theta + bias + drift * (t - t.mean()) + draws[0]), 2,
                     sigma_B=SB, precision=precision)
    assert abs(known["bias_m_s2_std"] / sb - 1.0) > 0.1 or abs(
        known["drift_m_s3_std"] / sd - 1.0) > 0.1
