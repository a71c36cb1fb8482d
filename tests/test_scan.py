"""The line scan: its statistic against the GLS likelihood ratio, its calibration records
against their covariance, its refusals, and one scan of a synthetic line end to end."""

import csv
import importlib
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.cli import main
from jaxtrack.inference.scan import calibration, detection, model, pipeline, refinement
from jaxtrack.summary import SCAN_COLUMNS

sc = importlib.import_module("jaxtrack.inference.scan")


def test_correlation_is_every_window_dot_product():
    rng = np.random.default_rng(0)
    y, H = rng.normal(size=300), rng.normal(size=(3, 40))
    direct = np.array([[h @ y[k:k + 40] for k in range(261)] for h in H])
    np.testing.assert_allclose(np.asarray(model.correlate(jnp.asarray(y), jnp.asarray(H))), direct,
                               atol=1e-10)


def test_statistic_is_the_gls_likelihood_ratio():
    """Against -2 log of the ratio of the two Gaussian likelihoods, amplitude maximised over
    c >= 0 by brute force: the settlement-free model (mean 0) and c * template."""
    rng = np.random.default_rng(1)
    n = 30
    t = np.arange(n)
    Sigma = 0.5 * np.exp(-np.abs(t[:, None] - t[None, :]) / 4.0) + 0.1 * np.eye(n)
    m = np.sin(t / 3.0) * np.exp(-t / 10.0)
    y = np.concatenate([0.7 * m + np.linalg.cholesky(Sigma) @ rng.normal(size=n),
                        np.zeros(5)])
    H = np.linalg.solve(Sigma, m)[None, :]
    E = np.array([m @ H[0]])
    stat, which, _ = model.statistic(jnp.asarray(y), jnp.asarray(H), jnp.asarray(E))
    cs = np.linspace(0.0, 3.0, 30001)

    def quad(r):
        return r @ np.linalg.solve(Sigma, r)

    w = y[:n]
    lr = quad(w) - min(quad(w - c * m) for c in cs)
    np.testing.assert_allclose(float(stat[0]), lr, rtol=1e-6)
    # a window the template anti-correlates with is no settlement: 0, not a negative one
    neg = model.statistic(jnp.asarray(-y), jnp.asarray(H), jnp.asarray(E))[0]
    assert float(neg[0]) == 0.0


def test_a_leftover_lifts_the_square_root_statistic_by_at_most_its_whitened_size():
    """The side-lobe rule's premise (scan._same): for any record y and leftover z,
    sqrt LR(y + z) <= sqrt LR(y) + sqrt(z' Sigma^-1 z), equal when z is the template; and
    the rule merges a peak within reach exactly when it is under the threshold once that
    bound (error x the detection's sqrt LR) is taken from it."""
    rng = np.random.default_rng(2)
    n = 30
    t = np.arange(n)
    Sigma = 0.5 * np.exp(-np.abs(t[:, None] - t[None, :]) / 4.0) + 0.1 * np.eye(n)
    m = np.sin(t / 3.0) * np.exp(-t / 10.0)
    H = np.linalg.solve(Sigma, m)[None, :]
    E = np.array([m @ H[0]])
    L = np.linalg.cholesky(Sigma)

    def root_lr(w):
        return float(np.sqrt(model.statistic(jnp.asarray(np.concatenate([w, [0.0]])),
                                           jnp.asarray(H), jnp.asarray(E))[0][0]))

    for _ in range(200):
        y, z = L @ rng.normal(size=n), rng.normal(scale=rng.uniform(0.01, 1.0), size=n)
        assert root_lr(y + z) <= root_lr(y) + np.sqrt(z @ np.linalg.solve(Sigma, z)) + 1e-12
    y = L @ rng.normal(size=n) + 3.0 * m  # a peak: the bound is reached along the template
    np.testing.assert_allclose(root_lr(y + 0.2 * m),
                               root_lr(y) + np.sqrt(0.04 * m @ np.linalg.solve(Sigma, m)),
                               rtol=1e-12)

    known = detection.Detection(100.0, 0.0, 10.0, 400.0, error=0.1)
    bound = (0.1 * 20.0 + np.sqrt(16.0)) ** 2  # 36: threshold 16
    for stat, apart, merged in ((0.99 * bound, 50.0, True), (1.01 * bound, 50.0, False),
                                (1.01 * bound, 5.0, True), (0.99 * bound, 120.0, False)):
        new = detection.Detection(100.0 + apart, 0.0, 8.0, stat, error=0.25)
        assert detection.same(known, new, 110.0, 16.0) is merged, (stat, apart)


def test_the_calibration_s_greedy_pass_merges_by_the_scan_s_rule():
    """greedy_heights on a white-noise-free record with two template-shaped peaks 60 samples
    apart (within reach): LR 400 and a smaller one, which counts only past
    (error x 20 + sqrt(floor))^2 — 36 with a fit's error (0.1), 81 with a template's (0.25)."""
    n = 40
    m = np.sin(np.arange(n) / 4.0) * np.hanning(n)
    E = float(m @ m)  # white noise of unit variance: H = m

    def heights(small, error):
        y = np.zeros(400)
        y[100:100 + n] += 20.0 / np.sqrt(E) * m
        y[160:160 + n] += np.sqrt(small / E) * m

        def local(r, s0, s1):
            st, which, a = (np.asarray(q) for q in model.statistic(
                jnp.asarray(r), jnp.asarray(m[None]), jnp.asarray([E])))
            return st[s0:s1], which[s0:s1], a[0, s0:s1] / E

        st, which, amp = local(y, 0, y.size - n + 1)
        return calibration.greedy_heights(y, st, which, amp, m[None], 16.0, spacing=1.0, reach=100.0,
                                  wavelengths=np.array([5.0]), local=local, error=error)

    np.testing.assert_allclose(heights(30.0, 0.1), [400.0], rtol=1e-9)
    np.testing.assert_allclose(heights(45.0, 0.1), [400.0, 45.0], rtol=1e-9)
    np.testing.assert_allclose(heights(45.0, 0.25), [400.0], rtol=1e-9)
    np.testing.assert_allclose(heights(90.0, 0.25), [400.0, 90.0], rtol=1e-9)


def test_calibration_records_have_the_spectrum_s_covariance():
    """FFT synthesis from a one-sided PSD (a resonance at 2 Hz, white noise added): the lag
    covariances of 4000 records (one vmapped draw) against the spectrum's own
    autocovariance (``noise.autocovariance``) plus the white variance at lag 0, within 5
    standard errors."""
    from jaxtrack.inference.noise import autocovariance

    rate, length = 100.0, 128
    df = 0.01
    f = 0.2 + df * (np.arange(2000) + 0.5)
    S = 1.0 / ((f**2 - 4.0) ** 2 + (0.4 * f) ** 2)
    eig = calibration.circulant_eigenvalues(f, df, S, rate, 1024) + 0.1
    ys = np.asarray(calibration.gaussian_records(jax.random.PRNGKey(0), eig, 4000, length))
    target = autocovariance(f, df, S, np.arange(length) / rate)
    target[0] += 0.1
    for lag in (0, 1, 10, 40):
        prod = ys[:, :length - lag] * ys[:, lag:]
        se = prod.mean(axis=1).std() / np.sqrt(ys.shape[0])
        assert abs(prod.mean() - target[lag]) < 5 * se, lag


def test_threshold_counts_peaks_per_km():
    heights = [[9.0, 1.0], [3.0], [7.0, 2.0], [0.5]]  # four settlement-free km
    # 0.5 per km over 4 km: two peaks above the threshold, so the third highest
    assert calibration.threshold(heights, 0.5) == 3.0
    assert calibration.exceedance(heights, 7.0) == 0.5
    assert calibration.exceedance(heights, 100.0) == 0.25  # at least 1 / km
    with pytest.raises(ValueError, match="calibration_km"):
        calibration.threshold(heights, 0.1)


def test_gaps_split_the_record_and_short_stretches_are_skipped():
    t = np.concatenate([np.arange(1000), 1010 + np.arange(50), 1100 + np.arange(400)]) * 0.002
    rec = jt.Record(time=t, acc=np.zeros(t.size), position=80.0 * t)
    line = model.Line.of(rec, 300, np.full(t.size, 80.0))
    pieces, gaps, short = line.pieces, line.gaps, line.short
    assert pieces == ((0, 1000), (1050, 1450))
    assert short == ((1000, 1050),)
    assert len(gaps) == 2 and gaps[0] == (pytest.approx(1.998), pytest.approx(2.02))


def test_scan_refusals_name_the_problem():
    t = np.arange(2000) * 0.002
    with pytest.raises(ValueError, match="needs the position_m column"):
        sc.scan(jt.Record(time=t, acc=np.sin(t)))
    x = 80.0 * t
    x[700] = x[698]  # a glitch 0.32 m back: a jump off the smoothed motion, named by its row
    with pytest.raises(ValueError, match=r"position_m at row 702 \(111.68 m\) lies -0.32 m"):
        sc.scan(jt.Record(time=t, acc=np.sin(t), position=x))
    short = np.arange(300) * 0.002
    with pytest.raises(ValueError, match="shorter than one window"):
        sc.scan(jt.Record(time=short, acc=np.sin(short), position=80.0 * short))
    with pytest.raises(ValueError, match="profile must be 'cosine', 'cosines:K'.* or 'free'"):
        sc.scan(jt.Record(time=t, acc=np.sin(t), position=80.0 * t), profile="spline")
    with pytest.raises(ValueError, match="carbody_acc_m_s2 is constant"):
        sc.scan(jt.Record(time=t, acc=np.zeros(t.size), position=80.0 * t))


def test_a_record_without_measurable_sensor_noise_is_refused():
    """The floor on the levels that ``ml_levels`` estimates: a window covariance with
    eigenvalues down to round-off; the sensor's share of the mean variance just under and
    at MIN_SENSOR_SHARE, and a record with no variance at all (0/0)."""
    from jaxtrack.inference.noise import ml_levels

    rec = jt.Record(time=np.arange(30) * 0.002, acc=np.arange(30.0), position=np.arange(30.0))
    lam = np.geomspace(1.0, 1e-16, 50)
    mean = float(np.mean(lam))
    f = sc.MIN_SENSOR_SHARE
    with pytest.raises(ValueError, match="no sensor noise the scan can measure"):
        pipeline._check_sensor_floor(rec, 1.0, 0.999 * f / (1.0 - f) * mean, lam)
    pipeline._check_sensor_floor(rec, 1.0, 1.001 * f / (1.0 - f) * mean, lam)
    # residuals drawn with no white part: ML puts the sensor at its floor, which is refused
    rng = np.random.default_rng(0)
    c2 = lam * rng.chisquare(1, size=(400, lam.size))
    scale, sensor_var = ml_levels(c2, np.broadcast_to(lam, c2.shape))
    with pytest.raises(ValueError, match="no sensor noise"):
        pipeline._check_sensor_floor(rec, scale, sensor_var, lam)
    # ... and with a white part of 1e-3 of the mean variance, accepted
    c2 = (lam + 1e-3 * mean) * rng.chisquare(1, size=(400, lam.size))
    pipeline._check_sensor_floor(rec, *ml_levels(c2, np.broadcast_to(lam, c2.shape)), lam)
    with pytest.raises(ValueError, match="no sensor noise"):
        pipeline._check_sensor_floor(rec, 0.0, 0.0, lam)


@pytest.mark.slow
@pytest.mark.optimised
def test_synth_then_scan_finds_and_sizes_every_settlement_on_a_line(tmp_path, capsys,
                                                                      monkeypatch):
    """Through the CLI: ``synth --line-m`` makes 450 m of line at the coarse preset with two
    settlements, random irregularity, 5 % noise and braking at 0.25 m/s^2; ``scan`` (same
    preset) finds both, each centre within 1 m, amplitude and wavelength within the
    issue's 15 % or, where the record holds less than that (the irregularity draw
    decides), within 3 of the fit's own standard deviations; anything else it reports
    must be a peak near the threshold, as settlement-free line gives at the stated rate
    (this draw's irregularity holds a 2.7 mm look-alike at 421 m, LR 21 against 19). The
    positions are a GNSS log's (10 Hz, 0.4 m RMS, interpolated), smoothed over the record,
    and each centre's standard deviation holds the smoothed position's. The accelerometer
    is DC-coupled and recorded in g: 1 g, a bias of 0.02 m/s^2 and a drift of 0.05 m/s^2
    over the record (and a slow wobble); the scan reports that bias along the line and
    each fit its own, within their stds.
    Every detection's fit after the first runs the first one's compiled programs: the
    process keeps no new memory mappings of compiled code per detection (a program keeps
    ~1 000; a long scan that compiled per detection reached vm.max_map_count and died)."""
    maps, response = [], refinement.response

    def counted(*args, **kw):  # the fitted response: the last thing a detection's fit runs
        out = response(*args, **kw)
        with open("/proc/self/maps") as fh:
            maps.append(sum(1 for _ in fh))
        return out

    monkeypatch.setattr(refinement, "response", counted)
    preset = ["--resolution", "coarse"]
    record = tmp_path / "line.csv"
    assert main(["synth", "--line-m", "450", "--amplitude-mm", "8,6", "--wavelength-m", "12,18",
                 "--centre-m", "200,400", "--x0-m", "80", "--braking-m-s2", "0.25",
                 "--noise", "0.05", "--irregularity", "chinese-hsr", *preset,
                 "--out", str(record)]) == 0
    # positions as a train's GNSS gives them: 10 Hz fixes 0.4 m RMS off, interpolated to
    # the samples (a fit per window refused such positions until they were smoothed)
    with open(record) as fh:
        table = list(csv.DictReader(fh))
    t = np.array([float(r["time_s"]) for r in table])
    x = np.array([float(r["position_m"]) for r in table])
    fixes = np.arange(t[0], t[-1] + 0.1, 0.1)
    gnss = np.interp(fixes, t, x) + np.random.default_rng(7).normal(0.0, 0.4, fixes.size)
    T = t[-1] - t[0]

    def bias(s):  # m/s^2, the sensor's own, at times s
        return 0.02 + 0.05 * (s - t[0]) / T + 0.003 * np.sin(2 * np.pi * (s - t[0]) / 20.0)

    g = 9.80665
    acc_g = np.array([float(r["carbody_acc_m_s2"]) for r in table]) / g + 1.0 + bias(t) / g
    with open(record, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "carbody_acc_g", "position_m"])
        for r, p, a in zip(table, np.interp(t, fixes, gnss), acc_g):
            w.writerow([r["time_s"], repr(float(a)), repr(float(p))])
    out = tmp_path / "scan"
    assert main(["scan", str(record), "--calibration-km", "100", *preset,
                 "--position-error-m", "0.4", "--out", str(out)]) == 0
    with open(out / "settlements.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == SCAN_COLUMNS if rows else False
    summary = json.loads((out / "scan.json").read_text())
    assert summary["false_alarm_rate_per_km"] == sc.DEFAULT_FALSE_ALARM_RATE
    assert (out / "scan.png").stat().st_size > 20_000
    truth = ((8.0, 12.0, 200.0), (6.0, 18.0, 400.0))
    for a, s, c in truth:
        near = [r for r in rows if abs(float(r["centre_m"]) - c) < 5.0]
        assert len(near) == 1, (c, rows)
        row = near[0]
        assert abs(float(row["centre_m"]) - c) < 1.0
        # the smoothed positions' own uncertainty, a tenth to a third of a metre, is in it
        assert 0.05 < summary["detections"][rows.index(row)]["position_std_m"] < 0.4
        assert float(row["centre_m_std"]) >= summary["detections"][rows.index(row)][
            "position_std_m"]
        for name, true in (("amplitude_mm", a), ("wavelength_m", s)):
            err = abs(float(row[name]) - true)
            assert err < max(0.15 * true, 3.0 * float(row[name + "_std"])), (name, row)
        assert float(row["false_alarm_probability"]) <= 0.01
    # anything else is a peak near the threshold, as settlement-free line gives at the
    # stated rate (0.05 per km; each with its false-alarm probability)
    for r in rows:
        if all(abs(float(r["centre_m"]) - c) >= 5.0 for _, _, c in truth):
            assert float(r["statistic"]) < 2.0 * summary["threshold_likelihood_ratio"], r
    # the peaks taken as a detection's leftovers: above the threshold, named by the
    # detection's fitted centre, and within its reach only as far as the rule allows
    dets = {d["centre_m"]: d for d in summary["detections"]}
    thr = summary["threshold_likelihood_ratio"]
    assert summary["merged_peaks"]
    for q in summary["merged_peaks"]:
        of = dets[min(dets, key=lambda c: abs(c - q["detection_centre_m"]))]
        assert of["centre_m"] == pytest.approx(q["detection_centre_m"], abs=1e-6)
        assert q["statistic"] > thr
        if q["within"] == "reach":
            error = sc.FIT_ERROR if of["fit_converged"] else sc.TEMPLATE_ERROR
            assert np.sqrt(q["statistic"]) <= error * np.sqrt(of["statistic"]) + np.sqrt(thr)
        else:
            # judged on the template grid; the fit has moved the detection's centre and
            # wavelength since, by far less than this
            assert abs(q["centre_m"] - of["centre_m"]) < q["wavelength_m"] + of["wavelength_m"]
    for d in summary["detections"]:
        assert d["leftover_statistic"] >= 0.0
        if d["leftover_centre_m"] is not None:
            assert 0.0 < abs(d["leftover_centre_m"] - d["centre_m"]) < summary["window_s"] * max(
                summary["speed_range_m_s"])
    # the bias, 1 g included: along the line and in each fit, within their stds
    line_bias = summary["bias"]
    assert line_bias["model"] == "drift" and line_bias["windows"] >= 1
    low, high = bias(t).min() + g, bias(t).max() + g
    assert low - 4 * line_bias["bias_m_s2_std"] <= line_bias["bias_m_s2"]["median"] <= (
        high + 4 * line_bias["bias_m_s2_std"])
    for d in summary["detections"]:
        if d.get("bias_at_s") is not None:
            assert abs(d["bias_m_s2"] - g - bias(d["bias_at_s"])) < 4 * d["bias_m_s2_std"], d
            assert abs(d["drift_m_s3"] - 0.05 / T) < 4 * d["drift_m_s3_std"] + 0.003, d
    assert f"{len(rows)} settlement(s)" in capsys.readouterr().out
    assert len(maps) >= 2 and max(b - a for a, b in zip(maps, maps[1:])) < 300, maps
