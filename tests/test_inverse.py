"""The inverse solver: twin experiments, the covariance, the parametrisations, bad input.

Twin experiments use the project's own model at a reduced size (a 70 m track,
the "coarse" resolution) so that each fit takes seconds; the records are made
with the exact contact law and fitted with the smooth one, as a real fit is.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.inference import experiment, fitting, solvers
from jaxtrack.inference.covariance import gauss_newton_covariance
from jaxtrack.inference.experiment import Experiment, bandpass, synthesize
from jaxtrack.inference.fitting import FitResult, fit
from jaxtrack.inference.profiles import CosineProfile, FreeProfile
from jaxtrack.modal import ModeCounts
from jaxtrack.record import MIN_SAMPLES, Record, read_record, write_record
from jaxtrack.resolution import RESOLUTIONS
from jaxtrack.summary import write_fit

TRACK = jt.Track(n_slabs=14)  # x from 2.5 to 72.5 m
DT, RAIL_WL, BASE_WL = RESOLUTIONS["coarse"]
MODES = ModeCounts.for_track(TRACK, rail_wavelength=RAIL_WL, base_wavelength=BASE_WL)
SPEED, X0 = 300.0 / 3.6, 25.0
MODEL = dict(track=TRACK, modes=MODES, dt=DT)


def _synth(settlement, seed, **kw):
    return synthesize(settlement, speed=SPEED, key=jax.random.PRNGKey(seed), x0=X0, noise=0.05,
                      **MODEL, **kw)


def _experiment(record, **kw):
    return Experiment.from_record(record, **MODEL, **kw)


def test_an_experiment_takes_any_vehicle_and_reads_its_sensor_car():
    """A one-car Train is the Vehicle to the experiment as to the dynamics; the record's
    sensor car must exist."""
    truth = jt.CosineSettlement(0.010, 10.0, 35.0)
    rec = synthesize(truth, speed=SPEED, x0=X0, contact=jt.SmoothContact(), sensor_offset=7.75,
                     **MODEL)  # the program car.predict runs below
    one = _experiment(rec, vehicle=jt.Train.of(1), sensor_offset=7.75)
    car = _experiment(rec, sensor_offset=7.75)
    np.testing.assert_allclose(np.asarray(one.predict(truth)), np.asarray(car.predict(truth)),
                               rtol=1e-10, atol=1e-12)
    assert one.coverage == pytest.approx(car.coverage)
    # and the record made by that model is what it predicts
    np.testing.assert_allclose(np.asarray(car.predict(truth)), rec.acc, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match=r"sensor_car must be a whole number in \[0, 0\]"):
        _experiment(rec, vehicle=jt.Train.of(1), sensor_car=1)


# --- twin experiments -----------------------------------------------------------------------

@pytest.mark.slow
def test_a_braking_record_is_fitted_as_measured():
    """Braking at 1 m/s^2 (the speed falls by 3 % over the record): the model follows the
    record's positions and recovers the settlement; fit.json gives the speed range."""
    from jaxtrack.summary import fit_summary

    truth = jt.CosineSettlement(0.010, 10.0, 40.0)
    rec = _synth(truth, seed=4, acceleration=-1.0)
    exp = _experiment(rec)
    assert exp.acceleration == pytest.approx(-1.0, rel=1e-6)
    result = fit(exp, CosineProfile(window=exp.coverage), noise="white",
                 start=[0.008, 12.0, 41.0], progress=None)
    np.testing.assert_allclose(result.params, [0.010, 10.0, 40.0], rtol=0.03)
    lo, hi = fit_summary(result, exp, resolution="coarse")["speed_range_kmh"]
    assert hi == pytest.approx(300.0) and lo == pytest.approx(3.6 * (SPEED - rec.elapsed[-1]))


@pytest.mark.slow
@pytest.mark.optimised
def test_free_form_fit_recovers_two_bumps(tmp_path):
    truth = jt.SettlementSum((jt.CosineSettlement(0.008, 8.0, 34.0),
                              jt.CosineSettlement(0.005, 10.0, 44.0)))
    exp = _experiment(_synth(truth, seed=1))
    profile = FreeProfile(window=exp.coverage)
    # from a level profile: nothing about the bumps is given
    result = fit(exp, profile, noise="white", start=np.zeros(profile.n_params), progress=None)
    x = np.linspace(*profile.window, 1001)
    err = np.asarray(result.settlement(x)) - np.asarray(truth(x))
    peak = float(np.max(truth(x)))
    assert np.sqrt(np.mean(err**2)) <= 0.15 * peak
    assert result.converged
    # the data term ends near the noise floor: 5 % noise is 0.0025 of the signal power
    assert result.data_loss < 2 * 0.05**2
    # the output writer of `jaxtrack fit --profile free`
    summary = write_fit(tmp_path, result, exp, resolution="coarse")
    rows = np.genfromtxt(tmp_path / "profile.csv", delimiter=",", names=True)
    assert rows.dtype.names == ("x_m", "settlement_mm", "std_mm")
    np.testing.assert_allclose(rows["settlement_mm"], 1e3 * result.params, rtol=1e-5, atol=1e-6)
    assert np.all(rows["std_mm"] > 0)
    assert json.loads((tmp_path / "fit.json").read_text()) == json.loads(json.dumps(summary))
    assert abs(summary["centre_m"] - 34.0) <= 1.5  # the deeper bump
    assert (tmp_path / "fit_profile.png").stat().st_size > 0


def test_loss_gradient_matches_central_differences():
    """Through band-pass, sensor offset, interpolation, reparametrisation and the whole run."""
    t = np.arange(151) / 500.0  # 0.3 s; any record will do for a derivative check
    rec = Record(time=t, acc=0.2 * np.sin(2 * np.pi * 4.0 * t), position=X0 + SPEED * t)
    exp = _experiment(rec, band=(0.0, 40.0), sensor_offset=8.75)
    profile = CosineProfile(window=(30.0, 50.0))
    theta = profile.to_unconstrained([0.008, 11.0, 39.0])

    def loss(th):
        r = exp.residual(profile.settlement(profile.to_physical(th)))
        return jnp.mean(r**2) / exp.reference_power

    g = jax.grad(loss)(theta)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1e-5
        fd = (loss(theta + e) - loss(theta - e)) / 2e-5
        assert abs(float(g[i]) - float(fd)) <= 1e-4 * abs(float(fd)) + 1e-9


# --- Gauss-Newton covariance: closed forms ---------------------------------------------------

class _Linear:
    """A stand-in experiment whose residual is linear in p: y = X p + noise."""

    def __init__(self, X, y):
        self.X, self.y = X, y
        self.reference_power = float(np.mean(y**2))

    def residual(self, p):
        return self.X @ p - self.y


class _Identity:
    def __init__(self, n, penalty=None):
        self.n_params, self._penalty = n, penalty

    def settlement(self, p):
        return p

    def penalty(self, p):
        return 0.0 * jnp.sum(p) if self._penalty is None else self._penalty(p)


def test_covariance_is_the_least_squares_closed_form():
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, 50)
    X = np.stack([np.ones_like(t), t], axis=1)
    y = 1.0 + 2.0 * t + 0.1 * rng.standard_normal(t.size)
    p_hat = np.linalg.lstsq(X, y, rcond=None)[0]
    r = X @ p_hat - y
    s2 = r @ r / (t.size - 2)
    expected = s2 * np.linalg.inv(X.T @ X)
    got = gauss_newton_covariance(_Linear(jnp.asarray(X), jnp.asarray(y)), _Identity(2), p_hat)
    np.testing.assert_allclose(got, expected, rtol=1e-10)


def test_covariance_with_penalty_is_the_ridge_posterior():
    rng = np.random.default_rng(1)
    X = rng.standard_normal((40, 3))
    y = X @ np.array([1.0, -2.0, 0.5]) + 0.2 * rng.standard_normal(40)
    lam = 0.3
    exp = _Linear(jnp.asarray(X), jnp.asarray(y))
    profile = _Identity(3, penalty=lambda p: lam * jnp.sum(p**2))
    # objective mean(r^2)/P + lam |p|^2 <=> least squares with ridge n P lam
    ridge = X.shape[0] * exp.reference_power * lam
    p_hat = np.linalg.solve(X.T @ X + ridge * np.eye(3), X.T @ y)
    r = X @ p_hat - y
    s2 = r @ r / (40 - 3)
    expected = s2 * np.linalg.inv(X.T @ X + ridge * np.eye(3))
    np.testing.assert_allclose(gauss_newton_covariance(exp, profile, p_hat), expected, rtol=1e-10)


def test_covariance_marks_undetermined_parameters_infinite():
    X = np.stack([np.ones(30), np.zeros(30)], axis=1)  # the second parameter does nothing
    y = np.linspace(0.0, 1.0, 30)
    cov = gauss_newton_covariance(_Linear(jnp.asarray(X), jnp.asarray(y)), _Identity(2),
                                  np.array([0.5, 0.0]))
    assert np.isfinite(cov[0, 0]) and np.isinf(cov[1, 1])
    assert np.isnan(cov[0, 1]) and np.isnan(cov[1, 0])


# --- parametrisations ---------------------------------------------------------------------

@pytest.mark.parametrize("count", [1, 3])
def test_cosine_profile_bounds_and_inverse(count):
    profile = CosineProfile(window=(30.0, 90.0), count=count, wavelength_range=(3.0, 40.0))
    rng = np.random.default_rng(count)
    for theta in 8.0 * rng.standard_normal((200, profile.n_params)):
        p = np.asarray(profile.to_physical(jnp.asarray(theta))).reshape(count, 3)
        assert np.all(p[:, 0] >= 0.0)
        assert np.all((p[:, 1] >= 3.0) & (p[:, 1] <= 40.0))
        assert np.all(p[:, 2] - 0.5 * p[:, 1] >= 30.0 - 1e-9)
        assert np.all(p[:, 2] + 0.5 * p[:, 1] <= 90.0 + 1e-9)
    for p in profile.grid():
        back = profile.to_physical(profile.to_unconstrained(p))
        np.testing.assert_allclose(back, p, rtol=1e-10)
    with pytest.raises(ValueError, match="start wavelength"):
        profile.to_unconstrained(np.tile([0.01, 50.0, 60.0], count))


def test_cosine_profile_needs_a_window_longer_than_the_shortest_wavelength():
    with pytest.raises(ValueError, match="must be longer than the shortest wavelength"):
        CosineProfile(window=(40.0, 42.0))


def test_free_profile_penalty_is_the_curvature_integral():
    """alpha * int Z''^2 dx for a sampled cosine bump: (A/2)^2 (2 pi/s)^4 s/2 in closed form."""
    A, s, c = 0.01, 10.0, 50.0
    exact = 7.0 * (A / 2) ** 2 * (2 * np.pi / s) ** 4 * s / 2
    errors = []
    for h in (0.04, 0.02, 0.01):
        profile = FreeProfile(window=(40.0, 60.0), spacing=h, smoothness=7.0)
        z = np.asarray(jt.CosineSettlement(A, s, c)(profile.nodes))
        errors.append(abs(float(profile.penalty(jnp.asarray(z))) / exact - 1.0))
    # first order in h (Z'' jumps at the section ends), and small
    assert errors[2] < 0.6 * errors[1] < 0.36 * errors[0]
    assert errors[2] < 2e-3


def test_free_profile_settlement_interpolates_its_nodes():
    profile = FreeProfile(window=(40.0, 60.0), spacing=2.0)
    v = np.arange(1.0, profile.n_params + 1) * 1e-3
    s = profile.settlement(jnp.asarray(v))
    np.testing.assert_allclose(s(profile.nodes), v, rtol=1e-12)
    assert float(s(40.0)) == 0.0 and float(s(60.0)) == 0.0
    back = profile.to_physical(profile.to_unconstrained(v))
    np.testing.assert_allclose(back, v, rtol=1e-12)


def test_bandpass_keeps_the_band_only():
    rate, n = 500.0, 1000
    t = np.arange(n) / rate
    slow, fast = np.sin(2 * np.pi * 2.0 * t), np.sin(2 * np.pi * 50.0 * t)
    out = np.asarray(bandpass(jnp.asarray(slow + fast), rate, (0.0, 10.0)))
    np.testing.assert_allclose(out, slow, atol=1e-10)


# --- records -------------------------------------------------------------------------------

def _record(n=100, rate=500.0):
    t = np.arange(n) / rate
    return Record(time=t, acc=0.1 * np.sin(2 * np.pi * 3 * t), position=X0 + SPEED * t)


def test_record_csv_round_trip(tmp_path):
    rec = _record()
    write_record(tmp_path / "r.csv", rec)
    back = read_record(tmp_path / "r.csv")
    for name in ("time", "acc", "position"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))


def test_kinematics_from_positions():
    speed, x0, acc, jerk = _record().kinematics()
    assert speed == pytest.approx(SPEED, rel=1e-12) and x0 == pytest.approx(X0, rel=1e-12)
    assert abs(acc) < 1e-8 and abs(jerk) < 1e-6  # a constant speed stays one


def _write(tmp_path, text):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


def _rows(n, fmt=lambda i: f"{i * 0.002},{0.01 * i}"):
    return "".join(fmt(i) + "\n" for i in range(n))


@pytest.mark.parametrize(
    "text, match",
    [
        ("time_s,acc\n" + _rows(30), "needs one acceleration column, carbody_acc_m_s2 or "
                                     "carbody_acc_g or carbody_acc; it has none"),
        ("time_s,carbody_acc_m_s2,carbody_acc_g\n" + _rows(30, lambda i: f"{i * 0.002},0,0"),
         "it has carbody_acc_m_s2, carbody_acc_g"),
        ("time_s,carbody_acc\n" + _rows(30), "the column carbody_acc does not say its unit"),
        ("carbody_acc_m_s2\n" + "0.1\n" * 30, r"missing the column\(s\) time_s"),
        ("", "is empty"),
        ("time_s,carbody_acc_m_s2\n" + _rows(5) + "0.01,abc\n" + _rows(30),
         r"row 7, column carbody_acc_m_s2: 'abc' is not a number"),
        ("time_s,carbody_acc_m_s2\n" + _rows(5) + "0.01,nan\n" + _rows(30),
         "row 7, column carbody_acc_m_s2 must be finite"),
        ("time_s,carbody_acc_m_s2\n" + _rows(5) + "inf,0.0\n" + _rows(30),
         "row 7, column time_s must be finite"),
        ("time_s,carbody_acc_m_s2\n" + _rows(30, lambda i: f"{0.002 * (i % 20)},0.1"),
         "time_s must be strictly increasing; row 22"),
        ("time_s,carbody_acc_m_s2\n" + _rows(MIN_SAMPLES - 1), "too few samples"),
        ("time_s,carbody_acc_m_s2\n" + _rows(5) + "0.01\n" + _rows(30), "row 7 has 1 cells"),
        ("time_s,carbody_acc_m_s2\n" + _rows(5) + "\n" + _rows(30), "row 7 is empty"),
    ],
)
def test_bad_csv_gives_a_clear_error(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        read_record(_write(tmp_path, text))


def test_nan_in_arrays_is_refused():
    t = np.arange(40) / 500.0
    acc = np.zeros(40)
    acc[3] = np.nan
    with pytest.raises(ValueError, match="carbody_acc_m_s2 must be finite; row 5"):
        Record(time=t, acc=acc)


def test_kinematics_of_a_braking_record():
    t = np.arange(400) / 500.0
    pos = X0 + SPEED * t - 0.5 * 0.8 * t**2 + 0.05 / 6 * t**3
    speed, x0, acc, jerk = Record(time=t, acc=np.zeros(400), position=pos).kinematics()
    assert (speed, x0, acc, jerk) == pytest.approx((SPEED, X0, -0.8, 0.05), rel=1e-6, abs=1e-9)
    rec = Record(time=t, acc=np.zeros(400), position=pos)
    lo, hi = rec.speed_range()
    end = t[-1]
    assert hi == pytest.approx(SPEED) and lo == pytest.approx(SPEED - 0.8 * end + 0.025 * end**2)


@pytest.mark.parametrize("change, match", [
    (lambda p: p.__setitem__(slice(150, None), p[150:] - 3.0),  # a step between rows 151, 152
     r"position_m at row 15[12] .* m from the smoothed motion, more than 0.5 m with no position "
     "error stated"),
    (lambda p: p.__setitem__(300, p[300] + 1.5),
     r"position_m at row 302 \(76.5 m\) lies \+1.\d+ m from the smoothed motion"),
])
def test_impossible_positions_are_refused_with_the_row(change, match):
    t = np.arange(400) / 500.0
    pos = X0 + SPEED * t
    change(pos)
    with pytest.raises(ValueError, match=match):
        Record(time=t, acc=np.zeros(400), position=pos).kinematics()


def test_a_record_with_a_gap_is_refused_with_its_rows():
    t = np.delete(np.arange(250) / 500.0, np.arange(200, 210))  # 10 samples lost
    rec = Record(time=t, acc=np.zeros(t.size), position=X0 + SPEED * t)
    with pytest.raises(ValueError, match=r"a gap in time_s: 0.022 s between rows 201 and 202 "
                                         r".*median step 0.002 s"):
        _experiment(rec)
    jitter = np.arange(250) / 500.0 + np.random.default_rng(0).uniform(-4e-4, 4e-4, 250)
    _experiment(Record(time=jitter, acc=np.zeros(250), position=X0 + SPEED * jitter))


def test_a_record_whose_train_stops_is_refused():
    t = np.arange(400) / 500.0
    pos = X0 + 0.3 * t - 0.5 * 1.0 * t**2  # stops at 0.3 s and would reverse
    with pytest.raises(ValueError, match="must run one way through the record"):
        Record(time=t, acc=np.zeros(400), position=pos).kinematics()


def test_a_speed_that_disagrees_with_the_positions_is_refused():
    with pytest.raises(ValueError, match="speed = 50 m/s disagrees"):
        _record().kinematics(speed=50.0)


def test_a_record_without_positions_needs_a_speed():
    rec = Record(time=np.arange(40) / 500.0, acc=np.ones(40))
    with pytest.raises(ValueError, match="speed must be given"):
        rec.kinematics()


def test_a_record_that_does_not_cover_a_section_is_refused():
    short = _record(n=100)  # 0.2 s: 16.5 m, less than the 22.5 m from lead to rear wheelset
    exp = _experiment(short)
    with pytest.raises(ValueError, match="does not cover a settlement section"):
        fit(exp, CosineProfile(window=(30.0, 40.0)), progress=None)


def test_a_window_outside_the_record_is_refused():
    exp = _experiment(_record(n=280))  # 0.558 s: every wheelset crosses [25, 51.5] m
    with pytest.raises(ValueError, match=r"does not cover the section \[45, 60\] m"):
        fit(exp, CosineProfile(window=(45.0, 60.0)), progress=None)


def test_a_record_longer_than_the_track_is_refused():
    with pytest.raises(ValueError, match="the record is too long for the track"):
        _experiment(_record(n=600))  # 1.2 s at 83 m/s from 25 m: past 72.5 m


def test_band_pass_needs_uniform_sampling_and_a_band_below_nyquist():
    t = np.sort(np.random.default_rng(0).uniform(0.0, 0.5, 200))
    uneven = Record(time=t, acc=np.sin(t), position=X0 + SPEED * t)
    with pytest.raises(ValueError, match="needs a uniformly sampled record"):
        _experiment(uneven, band=(0.5, 20.0))
    with pytest.raises(ValueError, match=r"band\[1\] must lie in"):
        _experiment(_record(n=200), band=(0.5, 400.0))


def test_cli_fit_reports_bad_input(tmp_path, capsys):
    from jaxtrack.cli import main

    path = _write(tmp_path, "time_s,acc\n" + _rows(30))
    assert main(["fit", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "needs one acceleration column, carbody_acc_m_s2" in capsys.readouterr().err
    good = tmp_path / "good.csv"
    write_record(good, _record())
    assert main(["fit", str(good), "--profile", "cosines:0", "--out", str(tmp_path / "o")]) == 2
    assert "--profile must be cosine, cosines:K" in capsys.readouterr().err
    assert main(["fit", str(good), "--slab-joint-m", "nan", "--out", str(tmp_path / "o")]) == 2
    assert "slab joint position must be finite" in capsys.readouterr().err
    assert main(["fit", str(good), "--band-hz", "0.5:20", "--out", str(tmp_path / "o")]) == 2
    assert "--band-hz needs --noise white" in capsys.readouterr().err


def test_band_pass_residual_dof_is_the_rank_of_the_filter():
    rec = _record(n=120)
    exp = _experiment(rec, band=(2.0, 40.0))
    rate = (rec.n - 1) / rec.elapsed[-1]
    F = np.stack([np.asarray(bandpass(jnp.asarray(e), rate, exp.band)) for e in np.eye(rec.n)])
    assert exp.residual_dof == np.linalg.matrix_rank(F, tol=1e-9)
    # without a band, the complement of the bias terms (a bias and a drift by default)
    P = np.stack([np.asarray(_experiment(rec).project(e)) for e in np.eye(rec.n)])
    assert _experiment(rec).residual_dof == np.linalg.matrix_rank(P, tol=1e-9) == rec.n - 2
    assert _experiment(rec, bias="none").residual_dof == rec.n


def test_csv_with_byte_order_mark_and_trailing_blank_lines_reads(tmp_path):
    path = tmp_path / "excel.csv"
    path.write_bytes(("\ufefftime_s,carbody_acc_m_s2\r\n" + _rows(30).replace("\n", "\r\n")
                      + "\r\n\r\n").encode("utf-8"))
    rec = read_record(path)
    assert rec.n == 30 and rec.position is None


def test_a_binary_file_is_refused(tmp_path):
    path = tmp_path / "bin.csv"
    path.write_bytes(b"time_s,carbody_acc_m_s2\n\xff\xfe\x00\x81")
    with pytest.raises(ValueError, match="is not a UTF-8 text CSV"):
        read_record(path)


def test_synthesize_refuses_a_record_that_would_not_cover_the_section():
    # the track ends at 72.5 m: from x0 = 25 m the rear wheelset gets no further than ~52 m
    with pytest.raises(ValueError, match=r"would not cover the section \[55, 65\] m"):
        synthesize(jt.CosineSettlement(0.01, 10.0, 60.0), speed=SPEED, x0=X0, **MODEL)
    with pytest.raises(ValueError, match=r"duration: a UniformSettlement has no section"):
        synthesize(jt.UniformSettlement(0.0), speed=SPEED, x0=X0, **MODEL)


def test_cli_refuses_a_record_too_short_for_any_section(tmp_path, capsys):
    from jaxtrack.cli import main

    path = tmp_path / "short.csv"
    write_record(path, _record(n=100))  # 0.2 s
    assert main(["fit", str(path), "--track-slabs", "14", "--out", str(tmp_path / "o")]) == 2
    assert "does not cover a settlement section" in capsys.readouterr().err


def test_profile_plot_survives_draws_past_the_bounds(tmp_path):
    """An amplitude within 1 std of 0: some draws are negative, which the plot must accept."""
    from jaxtrack.plotting import plot_fit_profile

    profile = CosineProfile(window=(30.0, 50.0))
    p = np.array([0.001, 10.0, 40.0])
    z = np.zeros(10)
    result = FitResult(profile=profile, params=p, std=np.array([0.002, 1.0, 1.0]),
                       cov=np.diag([0.002, 1.0, 1.0]) ** 2, loss=0.1, data_loss=0.1,
                       residual_rms=0.01, iterations=1, converged=True, reason="test", start=p,
                       grid=p[None], grid_loss=np.zeros(1), history=(), predicted=z,
                       measured=z, seconds=0.0)
    plot_fit_profile(result, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 0


@pytest.mark.slow
def test_passes_add_their_information():
    """Two records of one settlement at different speeds: the joint covariance is the inverse
    of the summed single-pass information, smaller than either pass's."""
    truth = jt.CosineSettlement(0.010, 10.0, 40.0)
    a = _experiment(_synth(truth, seed=1))
    b = _experiment(synthesize(truth, speed=250 / 3.6, key=jax.random.PRNGKey(2), x0=X0,
                               noise=0.05, **MODEL))
    profile = CosineProfile(window=(30.0, 50.0))
    p = np.array([0.010, 10.0, 40.0])
    ca, cb = (gauss_newton_covariance(e, profile, p) for e in (a, b))
    joint = gauss_newton_covariance([a, b], profile, p)
    np.testing.assert_allclose(joint, np.linalg.inv(np.linalg.inv(ca) + np.linalg.inv(cb)),
                               rtol=1e-8)
    assert np.all(np.diag(joint) < np.minimum(np.diag(ca), np.diag(cb)))
    loss = experiment.loss_fn((a, b), profile)
    la, lb = experiment.loss_fn((a,), profile), experiment.loss_fn((b,), profile)
    q = jnp.asarray(p * 1.05)
    assert float(loss(q)) == pytest.approx(0.5 * (float(la(q)) + float(lb(q))), rel=1e-12)


@pytest.mark.slow
def test_levenberg_marquardt_and_lbfgs_reach_one_optimum():
    """The two least-squares optimisers (Gauss-Newton with forward-mode Jacobians; optax's
    L-BFGS on reverse-mode gradients) minimise one loss: from one start they agree on the
    optimum. And the multi-start's scaled losses are the loss of c x each start's
    prediction, computed directly, at the c that minimises it; the starts are then ranked
    by their losses at those scales, computed directly."""
    truth = jt.CosineSettlement(0.010, 8.0, 37.0)
    rec = synthesize(truth, speed=SPEED, key=jax.random.PRNGKey(7), x0=X0, noise=0.05,
                     duration=0.5, **MODEL)
    exp = _experiment(rec)
    profile = CosineProfile(window=(30.0, 44.0))
    kw = dict(noise="white", start=[0.008, 9.0, 37.5], progress=None, ftol=1e-8)
    lm, lbfgs = fit(exp, profile, **kw), fit(exp, profile, method="lbfgs", **kw)
    assert lm.converged and lbfgs.converged and lbfgs.method == "lbfgs"
    np.testing.assert_allclose(lm.params, lbfgs.params, rtol=2e-4)
    assert lm.loss <= lbfgs.loss * (1 + 1e-6)
    assert lm.iterations < lbfgs.iterations
    with pytest.raises(ValueError, match="method must be 'lm' or 'lbfgs'"):
        fit(exp, profile, method="newton", **kw)

    P = jnp.asarray([[0.008, 8.0, 37.0], [0.004, 9.0, 38.0], [0.012, 7.0, 36.0]])
    d = exp.as_pass()
    key = solvers.profile_arg(profile)
    losses, scales, as_given = fitting._grid_losses(P, (d,), profile=key)
    y = exp.project(np.asarray(exp.measured))  # as the fit compares: the bias terms out
    for p, loss, c, loss1 in zip(P, *(np.asarray(v) for v in (losses, scales, as_given))):
        m = exp.project(np.asarray(experiment.predict(d, profile.settlement(p))))
        direct = [np.mean((k * m - y) ** 2) / np.mean(y**2) for k in (c, 1.05 * c, c / 1.05)]
        assert loss == pytest.approx(direct[0], rel=1e-9)
        assert direct[0] < min(direct[1:])
        assert loss1 == pytest.approx(np.mean((m - y) ** 2) / np.mean(y**2), rel=1e-9)
    # the fit ranks the starts by their exact losses at those scales, not the linear guess
    S, exact = fitting._scaled_starts(np.asarray(P), (d,), profile, key)
    np.testing.assert_allclose(S[:, 0], np.asarray(P)[:, 0] * np.asarray(scales), rtol=1e-12)
    np.testing.assert_array_equal(S[:, 1:], np.asarray(P)[:, 1:])
    for q, loss in zip(S, exact):
        m = exp.project(np.asarray(experiment.predict(d, profile.settlement(jnp.asarray(q)))))
        assert loss == pytest.approx(np.mean((m - y) ** 2) / np.mean(y**2), rel=1e-9)


@pytest.mark.slow
def test_the_gls_stage_starts_from_the_lowest_of_the_given_starts():
    """``gls_starts``: the first GLS round starts from the lowest of the starts given (and
    the least-squares optimum) under its own objective, computed here from the round's
    noise model; starts outside the profile's bounds are left out; a start no better than
    the least-squares optimum changes nothing."""
    truth = np.array([0.010, 8.0, 37.0])
    rec = synthesize(jt.CosineSettlement(*truth), speed=SPEED, key=jax.random.PRNGKey(7), x0=X0,
                     noise=0.05, duration=0.5, **MODEL)
    exp = _experiment(rec)
    profile = CosineProfile(window=(30.0, 44.0))
    # a least-squares stage stopped after one step, far from the optimum
    kw = dict(start=[0.005, 9.0, 38.0], max_iter=1, gls_rounds=1, lm_steps=1)
    said = []
    moved = fit(exp, profile, gls_starts=lambda p: [truth, [0.010, 8.0, 43.0]],
                progress=said.append, **kw)
    assert any("1 of 2 within bounds" in line for line in said)

    def chi2_half(p):
        return 0.5 * float(np.sum(np.asarray(
            moved.noise.whiten(exp.residual(profile.settlement(jnp.asarray(p))))) ** 2))

    first_gls = next(h for h in moved.history if h[1] == "gls")
    assert first_gls[2] == pytest.approx(chi2_half(truth), rel=1e-9)
    assert chi2_half(truth) < chi2_half(moved.white.params)

    plain = fit(exp, profile, progress=None, **kw)
    worse = fit(exp, profile, gls_starts=lambda p: [p * np.array([3.0, 1.0, 1.0])],
                progress=None, **kw)
    np.testing.assert_array_equal(worse.params, plain.params)
    assert np.abs(moved.params - plain.params).max() > 1e-4


def test_basin_starts_scale_the_amplitude_and_move_the_centre_around_one_cosine():
    from jaxtrack.inference.profiles import BASIN_OFFSETS, BASIN_SCALES

    p = np.array([0.008, 9.0, 40.0])
    P = CosineProfile(window=(30.0, 50.0)).basin_starts(p)
    assert P.shape == (len(BASIN_SCALES) * len(BASIN_OFFSETS) - 1, 3)
    assert not np.any(np.all(P == p, axis=1))  # the optimum itself is fit's own start
    assert set(np.round(P[:, 0] / p[0], 12)) == set(BASIN_SCALES)
    assert set(np.round(P[:, 2] - p[2], 12)) == set(BASIN_OFFSETS)
    np.testing.assert_array_equal(P[:, 1], p[1])
    with pytest.raises(ValueError, match="count = 2"):
        CosineProfile(window=(30.0, 50.0), count=2).basin_starts(np.tile(p, 2))


def _map_count():
    with open("/proc/self/maps") as fh:
        return sum(1 for _ in fh)


@pytest.mark.slow
def test_a_second_record_with_the_same_layout_reuses_the_compiled_fit():
    """Records and fit windows are arguments of the fit's compiled pieces, not constants in
    them: a second record of the same layout (another settlement, another noise draw,
    another speed) over a window of the same length elsewhere (a scan's next detection)
    compiles nothing new and keeps no new memory mappings of compiled code (each program
    keeps some 1 000, and a long scan that compiled per detection reached the kernel's
    vm.max_map_count and died in XLA's compiler), and its fit is its own."""
    pieces = (fitting._grid_losses, solvers.jacobian)
    small = dict(max_iter=3, gls_rounds=1, lm_steps=2, progress=None)

    def run(truth, seed, speed, window):
        rec = synthesize(truth, speed=speed, key=jax.random.PRNGKey(seed), x0=X0, noise=0.05,
                         duration=0.5, **MODEL)
        exp = _experiment(rec)
        return fit(exp, CosineProfile(window=window), **small)

    first = run(jt.CosineSettlement(0.010, 10.0, 38.0), 1, SPEED, (30.0, 44.0))
    sizes = [f._cache_size() for f in pieces]
    maps = _map_count()
    assert all(n >= 1 for n in sizes)
    second = run(jt.CosineSettlement(0.006, 8.0, 36.0), 2, 0.95 * SPEED, (29.3, 43.3))
    assert [f._cache_size() for f in pieces] == sizes
    assert _map_count() - maps < 200  # a recompiled Jacobian alone adds ~1 000
    assert np.abs(second.params - first.params).max() > 1e-4
    assert second.profile.window == (29.3, 43.3)
    # and the reused program gives what a fresh trace gives
    jax.clear_caches()
    again = run(jt.CosineSettlement(0.006, 8.0, 36.0), 2, 0.95 * SPEED, (29.3, 43.3))
    np.testing.assert_allclose(again.params, second.params, rtol=1e-9)


@pytest.mark.slow
def test_cli_fits_two_passes_with_one_settlement(tmp_path, capsys):
    from jaxtrack.cli import main

    model = ["--resolution", "coarse", "--track-slabs", "14"]
    paths = []
    for k, kmh in enumerate((300, 260)):
        paths.append(str(tmp_path / f"pass{k}.csv"))
        assert main(["synth", "--amplitude-mm", "10", "--wavelength-m", "10", "--centre-m", "40",
                     "--noise", "0.05", "--seed", str(k), "--x0-m", "25", "--speed-kmh",
                     str(kmh), *model, "--out", paths[-1]]) == 0
    out = tmp_path / "fit"
    assert main(["fit", *paths, "--start", "8,12,41", "--noise", "white", *model,
                 "--out", str(out)]) == 0
    summary = json.loads((out / "fit.json").read_text())
    assert [round(p["speed_kmh"]) for p in summary["passes"]] == [300, 260]
    assert summary["amplitude_mm"] == pytest.approx(10.0, rel=0.03)
    assert summary["centre_m"] == pytest.approx(40.0, abs=0.2)
    assert (out / "fit_acceleration.png").stat().st_size > 10_000
