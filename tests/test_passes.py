"""Repeated passes over one irregularity: their noise model together (inference.passes), and
lining them up (inference.alignment)."""

import dataclasses
import functools

import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.inference.covariance import jointly, per_pass, whitener
from jaxtrack.inference.experiment import Experiment
from jaxtrack.inference.noise import autocovariance, irregularity_response_psd, noise_model_for
from jaxtrack.inference.passes import pass_transfer, shared_noise_model
from jaxtrack.record import Record
from jaxtrack.resolution import model_resolution

TRACK = jt.Track()
COARSE = model_resolution(TRACK, "coarse")[0]
RATE, N = 200.0, 120
SPEED = 300 / 3.6
X0 = 30.0
N_FREQ = 1500


def _pass(x0=X0, speed=SPEED, bias="none", n=N, sensor_offset=0.0):
    """A record of n zeros (its values do not enter the noise model) run at constant speed;
    one channel per sensor offset."""
    channels = np.size(sensor_offset)
    rec = Record(time=np.arange(n) / RATE,
                 acc=np.zeros(n) if channels == 1 else np.zeros((channels, n)))
    return Experiment.from_record(rec, speed=speed, x0=x0, track=TRACK, modes=COARSE,
                                  contact=jt.SmoothContact(), bias=bias,
                                  sensor_offset=sensor_offset)


A = _pass()
# one slab period on: the same linearisation, the irregularity seen 1 period later
B = _pass(x0=X0 + float(TRACK.period))


@functools.cache
def _transfer():
    return pass_transfer(A)  # A's and B's: one vehicle and sensor, one slab period apart


def _shared(passes, **kw):
    """The shared model of passes of A's sensor, its transfer function made once."""
    return shared_noise_model(passes, n_freq=N_FREQ, transfers=[_transfer()] * len(passes),
                              **kw)


def _covariance(model):
    return model.at_levels(1.0, 0.0).covariance()


def test_one_pass_is_the_single_record_model():
    """Written over wavenumbers, one pass at constant speed is the single record's model on
    its frequency grid f = v kappa: the same covariance to round-off, for one channel and
    for two (the centre and over the front bogie, their cross-covariance included)."""
    two = _pass(sensor_offset=(0.0, 7.75), bias="drift")
    for e in (A, two):
        joint = shared_noise_model([e], n_freq=N_FREQ)
        single = noise_model_for(e, n_freq=N_FREQ)
        R1, R2 = _covariance(joint), _covariance(single)
        np.testing.assert_allclose(R1, R2, rtol=1e-8, atol=1e-10 * np.max(np.abs(R2)))
        assert joint.pass_sizes == (e.record.values,)
    np.testing.assert_allclose(joint.bias_basis, single.bias_basis)


def test_a_pass_a_period_on_sees_the_irregularity_a_lag_later():
    """Two passes at one speed, the second starting one slab period (L) further on: the
    stationary response's cross-covariance is its autocovariance at the lag t_i - t_k - L/v,
    from the single record's spectrum; each pass's own block is the single record's."""
    joint = _shared([A, B])
    R = _covariance(joint)
    scenario = jt.Scenario(TRACK, jt.Vehicle(), jt.UniformSettlement(0.0), speed=SPEED,
                           contact=jt.SmoothContact(), x0=X0)
    f, df, S = irregularity_response_psd(scenario, modes=COARSE, n_freq=N_FREQ)
    t = np.asarray(A.record.elapsed)
    lag = t[:, None] - t[None, :] - float(TRACK.period) / SPEED
    scale = np.max(np.abs(R))
    np.testing.assert_allclose(R[:N, N:], autocovariance(f, df, S, lag), atol=1e-8 * scale)
    np.testing.assert_allclose(R[N:, :N], R[:N, N:].T, atol=1e-12 * scale)
    np.testing.assert_allclose(R[N:, N:], autocovariance(f, df, S, t[:, None] - t[None, :]),
                               atol=1e-8 * scale)
    assert np.max(np.abs(R[:N, N:])) > 0.1 * scale  # correlated, not independent


def test_misaligned_passes_share_the_long_waves_only():
    """Passes whose positions may be off by a metre as a whole: their cross-covariance is
    attenuated, a little (the car body answers mostly to waves tens of metres long, which a
    metre does not put out of line), each pass's own block is unchanged, and the whole is
    still a covariance (positive semi-definite). Off by tens of metres, they no longer
    share much."""
    aligned = _covariance(_shared([A, B]))
    loose = _shared([A, B], alignment_std=[1.0, 0.5])
    R = _covariance(loose)
    scale = np.max(np.abs(aligned))
    np.testing.assert_allclose(R[:N, :N], aligned[:N, :N], atol=1e-9 * scale)
    np.testing.assert_allclose(R[N:, N:], aligned[N:, N:], atol=1e-9 * scale)
    ratio = np.linalg.norm(R[:N, N:]) / np.linalg.norm(aligned[:N, N:])
    assert 0.5 < ratio < 0.99
    lost = _covariance(_shared([A, B], alignment_std=[30.0, 30.0]))
    assert np.linalg.norm(lost[:N, N:]) < 0.2 * np.linalg.norm(aligned[:N, N:])
    assert np.min(np.linalg.eigvalsh(R)) > -1e-9 * scale
    with pytest.raises(ValueError, match=r"alignment_std: one finite value >= 0 m per pass"):
        _shared([A, B], alignment_std=[1.0])


def test_a_pass_run_twice_tells_what_one_does_with_half_the_sensor_noise():
    """Two passes exactly alike (same start, speed, sensor) under one irregularity: their
    irregularity responses are one, so a Jacobian seen twice carries the information
    J^T (s R + sigma^2 / 2)^-1 J of one pass with half the sensor noise variance, not the
    twice one pass's that independent passes would claim; with each pass's bias and drift
    profiled out alike."""
    a = _pass(bias="drift")
    joint = _shared([a, a])
    single = noise_model_for(a, n_freq=N_FREQ)
    s, sigma = 1.0, 0.3 * np.sqrt(np.mean(single.eigvals))
    rng = np.random.default_rng(0)
    # mostly along the irregularity response, where sharing it tells
    J = single.eigvecs[:, -3:] @ rng.normal(size=(3, 3)) + 0.01 * rng.normal(size=(N, 3))
    Jw = jointly(joint.at_levels(s, sigma))([J, J])
    one = whitener(single.at_levels(s, sigma / np.sqrt(2.0)))(J)
    info = one.T @ one
    np.testing.assert_allclose(Jw.T @ Jw, info, rtol=1e-7, atol=1e-9 * np.max(np.abs(info)))
    twice = per_pass([whitener(single.at_levels(s, sigma))] * 2)([J, J])
    assert np.all(np.diag(twice.T @ twice) > 1.3 * np.diag(one.T @ one))
    assert joint.bias == 2 and joint.bias_basis.shape == (2 * N, 4)
    assert joint.info["shared_irregularity"]["passes"] == 2


def test_passes_of_different_bias_models_are_refused():
    with pytest.raises(ValueError, match=r"every pass needs the same bias model \(bias\)"):
        _shared([A, _pass(bias="drift")])


def test_a_fit_refuses_a_noise_model_of_other_passes():
    one = _shared([A])
    with pytest.raises(ValueError, match=r"noise: a model of passes of \[120\] values; the "
                                         r"passes have \[120, 120\]"):
        jt.fit([A, B], jt.CosineProfile((35.0, 45.0)), noise=one, progress=None)
    with pytest.raises(ValueError, match=r"the noise model of pass 2 has 240 values; its "
                                         r"record has 120"):
        jt.fit([A, B], jt.CosineProfile((35.0, 45.0)), noise=(one, _shared([A, B])),
               progress=None)


@pytest.mark.slow
@pytest.mark.optimised
def test_two_passes_over_one_irregularity_are_fitted_under_one_likelihood():
    """Two twin records at 300 and 330 km/h over one draw of the irregularity, fitted with
    the default noise model: one model of both passes (one irregularity level, one sensor
    level), the estimate within 4 standard deviations of the truth, each pass's bias
    reported with its std, and fit.json's summary saying so."""
    import jax

    from jaxtrack.summary import fit_summary

    long = jt.Track(n_slabs=24, x_start=-47.5)
    modes, dt = model_resolution(long, "coarse")
    truth = np.array([0.010, 12.0, 40.0])
    irr = jt.sample_irregularity(jax.random.PRNGKey(11), long.x_start, long.x_end)
    passes = [jt.Experiment.from_record(jt.synthesize(
        jt.CosineSettlement(*truth), speed=kmh / 3.6, x0=25.0, track=long, modes=modes, dt=dt,
        irregularity=irr, lead_in=50.0, noise=0.05, key=jax.random.PRNGKey(5 + k)),
        track=long, modes=modes, dt=dt) for k, kmh in enumerate((300, 330))]
    res = jt.fit(passes, jt.CosineProfile((27.0, 52.0)), start=[0.008, 14.0, 41.0],
                 progress=None)
    assert res.noise.pass_sizes == tuple(e.record.n for e in passes)
    assert np.all(np.abs(res.params - truth) <= 4 * res.std)
    assert 0.3 <= res.noise.irregularity_scale <= 3.0
    assert len(res.bias) == 2 and all(b["bias_m_s2_std"] > 0 for b in res.bias)
    summary = fit_summary(res, passes, resolution="coarse")
    assert summary["noise"]["shared_irregularity"]["passes"] == 2
    assert "interaction with the settlement" in summary["uncertainty"]["excludes"]
    assert [p["bias"]["model"] for p in summary["passes"]] == ["drift", "drift"]
    # the second pass located 0.8 m short (a GNSS offset on another day): lined up with the
    # settlement, its offset comes out within 0.3 m and 3 stds, and the settlement as before
    late = dataclasses.replace(passes[1].record,
                               position=np.asarray(passes[1].record.position) - 0.8)
    shifted = [passes[0], jt.Experiment.from_record(late, track=long, modes=modes, dt=dt)]
    profile = jt.CosineProfile((27.0, 50.0))  # what the shifted pass still covers
    lined = jt.fit(shifted, profile, start=[0.008, 14.0, 41.0], align=True, progress=None)
    assert abs(lined.offsets[0] - 0.8) <= min(0.3, 3 * lined.offsets_std[0])
    assert np.all(np.abs(lined.params - truth) <= 4 * lined.std)
    entry = fit_summary(lined, shifted, resolution="coarse")["passes"][1]
    assert entry["offset_m"] == pytest.approx(lined.offsets[0])
    with pytest.raises(ValueError, match=r"align: lining up passes needs several records"):
        jt.fit(shifted[:1], profile, align=True, progress=None)


def test_the_cli_lines_up_passes_only_where_it_can(tmp_path, capsys):
    from jaxtrack.cli import main

    for extra in ([], ["b.csv", "--noise", "white"], ["b.csv", "--profile", "free"]):
        assert main(["fit", "a.csv", *extra, "--align-passes", "--out", str(tmp_path)]) == 2
        assert "--align-passes lines up several records of a cosine profile" in \
            capsys.readouterr().err


def test_the_centre_s_position_error_is_the_first_pass_s_when_the_passes_are_lined_up():
    """Taken as located, K passes each place the settlement with an error of its own, and
    the fitted centre is their mean: its position error is that of a mean of independent
    errors. Lined up on the first pass (``fit(align=True)``), the centre is in the first
    pass's chainage, and the first pass's position error is the centre's, however many
    passes were lined up on it."""
    from types import SimpleNamespace

    from jaxtrack.summary import _position_std_at

    t = np.arange(400) / RATE
    passes = [SimpleNamespace(record=Record(time=t, acc=np.zeros(t.size),
                                            position=X0 + SPEED * t, position_error=1e-3,
                                            position_drift=drift),
                              chainage=lambda x: x)
              for drift in (0.3, 0.6, 0.2)]
    centre = np.array([X0 + SPEED * 1.0])
    np.testing.assert_allclose(_position_std_at(passes, centre, lined_up=True), 0.3, rtol=1e-3)
    mean_of_three = np.sqrt(0.3 ** 2 + 0.6 ** 2 + 0.2 ** 2) / 3
    np.testing.assert_allclose(_position_std_at(passes, centre), mean_of_three, rtol=1e-3)
