"""The motion smoothed from measured positions: against the true motion of simulated GNSS and
odometer logs, its uncertainty against the scatter of many draws, and what it refuses."""

import numpy as np
import pytest

from jaxtrack.motion import MAX_POSITION_SIGMAS, smooth_motion
from jaxtrack.record import Record

V0, BRAKING, X0 = 300 / 3.6, 0.25, 150.0


def true_position(t):
    return X0 + V0 * t - 0.5 * BRAKING * t**2


def gnss_log(seed, duration=12.0, rate=10.0, error=0.4):
    t = np.arange(0.0, duration, 1.0 / rate)
    return t, true_position(t) + np.random.default_rng(seed).normal(0.0, error, t.size)


def coverage(draws):
    """Share of ``(estimate - truth) / std`` draws within 2 (95 % for an honest std)."""
    z = np.asarray(draws)
    return float(np.mean(np.abs(z) < 2.0))


def test_a_gnss_log_smoothed_within_its_stated_uncertainty():
    """10 Hz positions 0.4 m RMS off over 12 s of braking (the issue's GNSS log): the smoothed
    position is within 0.45 m of the truth, its speed within 1 %, and its standard
    deviation honest: over 300 logs the truth lies within 2 of them at 95 % (a binomial 95 %
    interval of 92-97 %), whether the error is stated or estimated from the scatter."""
    probe = np.linspace(0.5, 11.5, 5)
    for error in (0.4, None):
        z = []
        for seed in range(300):
            t, x = gnss_log(seed)
            m = smooth_motion(t, x, error=error)
            est = m.position(probe)
            assert np.max(np.abs(est - true_position(probe))) < 0.45
            assert np.max(np.abs(m.speed(probe) - (V0 - BRAKING * probe))) < 0.01 * V0
            z.append((est - true_position(probe)) / m.position_std(probe))
        assert 0.92 <= coverage(z) <= 0.98, (error, coverage(z))
        if error is None:
            assert m.error == pytest.approx(0.4, rel=0.2)


def test_positions_interpolated_from_a_slower_log_do_not_shrink_the_uncertainty():
    """The same log interpolated to a 500 Hz accelerometer's samples: 50 samples per fix,
    correlated; the covariance is scaled by their integrated autocorrelation (tens of
    samples), so the truth still lies within 2 standard deviations at 90-98 %; taken as
    independent samples, it would at about half that."""
    z, naive = [], []
    for seed in range(200):
        fixes, gnss = gnss_log(seed)
        t = np.arange(0.0, 11.9, 1.0 / 500)
        m = smooth_motion(t, np.interp(t, fixes, gnss))
        k = np.random.default_rng(1000 + seed).integers(0, t.size, 3)
        err = m.position(t[k]) - true_position(t[k])
        z.append(err / m.position_std(t[k]))
        naive.append(err / (m.position_std(t[k]) / np.sqrt(m.correlation)))
    assert m.correlation > 10
    assert 0.90 <= coverage(z) <= 0.98, coverage(z)
    assert coverage(naive) < 0.7


def test_a_dropout_is_bridged_and_less_certain():
    """60 s of an odometer-aided GNSS log with 20 s lost in a tunnel: across the gap the
    motion keeps its braking, within 1 m of the truth and within 3 of its standard
    deviations, which are larger there than where there are positions."""
    t = np.arange(0.0, 60.0, 0.1)
    keep = (t < 20.0) | (t > 40.0)
    rng = np.random.default_rng(3)
    m = smooth_motion(t[keep], true_position(t[keep]) + rng.normal(0.0, 0.4, keep.sum()),
                      error=0.4)
    mid, outside = np.array([30.0]), np.array([10.0, 50.0])
    err = float(m.position(mid)[0] - true_position(mid)[0])
    assert abs(err) < 1.0 and abs(err) < 3.0 * float(m.position_std(mid)[0])
    assert float(m.position_std(mid)[0]) > 2.0 * float(np.max(m.position_std(outside)))


def test_a_jump_is_refused_with_its_row_noise_is_not():
    """A position 5 m off (an odometer reset at one fix) is refused, naming its row, against
    a stated 0.4 m error; noise up to its worst draw (here ~3 sigma) is not."""
    t, x = gnss_log(0, duration=30.0)
    m = smooth_motion(t, x, error=0.4)
    assert np.max(np.abs(x - m.position(t))) > 2.5 * 0.4
    x[123] += 5.0
    with pytest.raises(ValueError, match=rf"position_m at row 125 .* times the stated position "
                                         rf"error \(0.4 m\); at most {MAX_POSITION_SIGMAS:g}"):
        smooth_motion(t, x, error=0.4)


def test_a_train_that_stops_and_reverses_is_refused():
    t = np.arange(0.0, 20.0, 0.1)
    x = 100.0 + 5.0 * t - 0.5 * 0.5 * t**2  # stops at 10 s, then runs back
    with pytest.raises(ValueError, match="must run one way through the record .* smoothed speed is -"):
        smooth_motion(t, x, error=0.05)


def test_a_record_with_stated_position_error_takes_noisy_positions():
    """A fit's record: the issue's GNSS positions (0.4 m RMS) on 1.5 s of samples. Without a
    stated error they are refused (the old 0.5 m rule); with it the kinematics come from the
    smoothed motion, the speed within 3 % of the truth (1.5 s of 10 Hz fixes say little more
    about it: a scan's windows follow the whole record's motion instead)."""
    t = np.arange(0.0, 1.5, 1.0 / 500)
    fixes, gnss = gnss_log(11, duration=1.6)
    pos = np.interp(t, fixes, gnss)
    rec = Record(time=t, acc=np.zeros(t.size), position=pos)
    if np.max(np.abs(pos - true_position(t))) > 0.5:
        with pytest.raises(ValueError, match="no position error stated"):
            rec.kinematics()
    speed, x0, _, _ = Record(time=t, acc=np.zeros(t.size), position=pos,
                             position_error=0.4).kinematics()
    assert speed == pytest.approx(V0, rel=0.03) and x0 == pytest.approx(X0, abs=0.6)
    with pytest.raises(ValueError, match=r"position_error must lie in \(0, inf\) m"):
        Record(time=t, acc=np.zeros(t.size), position=pos, position_error=-0.4)


def test_positions_in_chainage(tmp_path, capsys):
    """An odometer's distance as the line's chainage: OFFSET + SCALE x position_m, the stated
    error scaled alike; a scale that is not positive is refused, by the command line too,
    before anything is computed."""
    t = np.arange(0.0, 1.0, 0.002)
    rec = Record(time=t, acc=np.zeros(t.size), position=true_position(t), position_error=0.2)
    km = rec.in_chainage(52_000.0, 1.001)
    np.testing.assert_allclose(km.position, 52_000.0 + 1.001 * true_position(t), rtol=1e-15)
    assert km.position_error == pytest.approx(0.2002)
    assert km.kinematics()[0] == pytest.approx(1.001 * V0, rel=1e-9)
    with pytest.raises(ValueError, match=r"chainage scale must lie in \(0, inf\); got 0.0"):
        rec.in_chainage(0.0, 0.0)
    from jaxtrack.cli import main
    from jaxtrack.record import write_record

    path = tmp_path / "line.csv"
    write_record(path, rec)
    assert main(["scan", str(path), "--chainage-scale", "-1", "--out", str(tmp_path)]) == 2
    assert "chainage scale must lie in (0, inf); got -1.0" in capsys.readouterr().err


def test_a_separate_position_log_with_a_dropout_gives_the_record_its_motion(tmp_path, capsys):
    """A 500 Hz record without positions and a 10 Hz GNSS log of its run (0.5 m RMS, a 20 s
    tunnel dropout) on the same clock: the record follows the log's smoothed motion,
    within 0.5 m of the truth where there are fixes and within 3 standard deviations
    throughout, less certain in the tunnel;
    in chainage the motion moves with it. Refused: a log that does not span the record, a
    record that has positions of its own, a log with times out of order (by the command
    line too)."""
    from jaxtrack.cli import main
    from jaxtrack.record import read_position_log, write_record

    t_log = np.arange(0.0, 60.0, 0.1)
    keep = (t_log < 20.0) | (t_log > 40.0)
    rng = np.random.default_rng(11)
    fixes = true_position(t_log[keep]) + rng.normal(0.0, 0.5, keep.sum())
    t = np.arange(5.0, 55.0, 0.002)
    rec = Record(time=t, acc=np.zeros(t.size)).with_position_log(t_log[keep], fixes, error=0.5)
    err = rec.position - true_position(t)
    std = rec.motion.position_std(t)
    fixed = (t < 20.0) | (t > 40.0)
    assert np.max(np.abs(err[fixed])) < 0.5 and np.max(np.abs(err) / std) < 3.0
    assert np.max(std[(t > 25) & (t < 35)]) > 2.0 * np.max(std[t < 15])
    assert rec.smoothed_motion() is rec.motion and rec.position_error == 0.5
    km = rec.in_chainage(10_000.0, 1.001)
    np.testing.assert_allclose(km.smoothed_motion().position(t), 10_000.0 + 1.001 * rec.position,
                               rtol=1e-12)
    with pytest.raises(ValueError, match="covers t = 0 to 59.9 s; the samples of record run from "
                                         "20 to 69.998 s: the position log must span"):
        Record(time=t + 15.0, acc=np.zeros(t.size)).with_position_log(t_log[keep], fixes)
    with pytest.raises(ValueError, match="has a position_m column of its own"):
        rec.with_position_log(t_log[keep], fixes)
    log = tmp_path / "gnss.csv"
    log.write_text("time_s,position_m\n" + "".join(f"{a!r},{b!r}\n" for a, b in
                                                   zip(t_log[keep].tolist(), fixes.tolist())))
    t2, x2 = read_position_log(log)
    np.testing.assert_array_equal(t2, t_log[keep])
    log.write_text("time_s,position_m\n0,0\n0.2,1\n0.1,2\n0.3,3\n")
    with pytest.raises(ValueError, match=r"time_s must increase; row 4 \(0.1 s\) does not follow"):
        read_position_log(log)
    path = tmp_path / "acc.csv"
    write_record(path, Record(time=t[:500], acc=np.zeros(500)))
    assert main(["scan", str(path), "--positions", str(log), "--out", str(tmp_path)]) == 2
    assert "time_s must increase" in capsys.readouterr().err


def test_a_stated_drift_and_odometer_scale_error_make_the_position_std_honest(tmp_path):
    """Positions with a slow drift (an offset over a 12 s record, 0.3 m RMS) and an
    odometer's scale error (0.1 %, about the first position) on top of 0.4 m white noise:
    the smoothed position's own std, which sees only the white noise, leaves the truth
    outside 2 of them far more than 5 % of the time; with both stated on the record, the
    truth lies within 2 ``Record.position_std`` at 92-98 % over 300 logs. The sidecar and
    the command line state them, and out-of-range values are refused by name."""
    import json

    from jaxtrack.metadata import read_metadata

    probe = np.linspace(0.5, 11.5, 5)
    own, stated = [], []
    for seed in range(300):
        rng = np.random.default_rng(5000 + seed)
        t, x = gnss_log(seed)
        x = x[0] + (x - x[0]) * (1.0 + 0.001 * rng.standard_normal()) + 0.3 * rng.standard_normal()
        rec = Record(time=t, acc=np.zeros(t.size), position=x, position_error=0.4,
                     position_drift=0.3, position_scale_error=0.001)
        m = rec.smoothed_motion()
        err = m.position(probe) - true_position(probe)
        own.append(err / m.position_std(probe))
        stated.append(err / rec.position_std(probe))
    assert coverage(own) < 0.85
    assert 0.92 <= coverage(stated) <= 0.98, coverage(stated)
    path = tmp_path / "r.meta.json"
    path.write_text(json.dumps({"position_drift_m": 0.3, "odometer_scale_error": 0.001}))
    meta = read_metadata(path)
    assert (meta.position_drift_m, meta.odometer_scale_error) == (0.3, 0.001)
    for fields, match in (({"odometer_scale_error": 0.5}, r"odometer_scale_error must lie in "
                                                          r"\[0, 0.1\]"),
                          ({"position_drift_m": -1.0}, "position_drift_m must be a number")):
        path.write_text(json.dumps(fields))
        with pytest.raises(ValueError, match=match):
            read_metadata(path)
    with pytest.raises(ValueError, match="position_drift must lie in"):
        Record(time=t, acc=np.zeros(t.size), position=x, position_drift=float("nan"))
