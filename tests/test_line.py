"""A line run on a moving track segment against one long track, and its hand-over's parts."""

import jax
import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.cli import main
from jaxtrack.line import line_reach, simulate_line
from jaxtrack.modal import sine_shift
from jaxtrack.record import read_record
from jaxtrack.resolution import model_resolution

LONG = jt.Track(n_slabs=80)  # 400 m: holds every segment the line run below lays


def test_sine_shift_is_the_projection_of_the_moved_modes():
    """The closed form against quadrature of sin(j pi s/L) sin(k pi (s+d)/L) over [0, L-d]."""
    L, d, n = 150.0, 20.0, 12
    s = np.linspace(0.0, L - d, 400001)
    j = np.arange(1, n + 1)
    moved = np.sin(np.pi * j[:, None] * (s[None, :] + d) / L)
    here = np.sin(np.pi * j[:, None] * s[None, :] / L)
    w = np.full(s.size, s[1] - s[0])  # trapezoid weights
    w[[0, -1]] *= 0.5
    quad = 2.0 / L * (here * w) @ moved.T
    np.testing.assert_allclose(sine_shift(n, L, d), quad, atol=1e-10)
    np.testing.assert_array_equal(sine_shift(n, L, 0.0), np.eye(n))


@pytest.mark.slow
def test_a_line_run_on_a_moving_segment_is_the_run_on_one_long_track():
    """2.5 s over 210 m of irregular line, braking, a 10 mm settlement met after four hops:
    the 150 m segment, re-laid ten times, against one 400 m track (640 rail modes: the
    same modal density). The car-body acceleration is what the scan reads: within 1e-3 of
    its RMS (measured 4e-4). Each hand-over projects the rail's deflection under the wheels,
    whose sine series is truncated at the rail's shortest modal wavelength, onto a series
    moved by the hop: a jolt in the wheel force of 0.1-0.3 % of the static wheel load
    (measured up to 195 N at constant speed), within 0.6 %. A hand-over that lost the
    track's state (no projection) would be off by the whole deflection basin."""
    settlement = jt.CosineSettlement(0.010, 10.0, 152.5)
    irr = jt.sample_irregularity(jax.random.PRNGKey(1), LONG.x_start, LONG.x_end)
    scn = jt.Scenario(settlement=settlement, irregularity=irr, x0=55.0, acceleration=-0.25)
    line = simulate_line(scn, duration=2.5)
    assert np.all(np.asarray(line.result) == jt.RESULTS.successful)
    starts = np.asarray(line.segment_start)
    assert starts.size == 10 and np.all(np.diff(starts) > 0)
    ref = jt.simulate(scn.replace(track=LONG), duration=2.5)
    n = line.t.size
    every = line.save_every
    np.testing.assert_allclose(np.asarray(line.t), np.asarray(ref.t)[::every][:n], atol=1e-12)
    np.testing.assert_allclose(np.asarray(line.wheel_x), np.asarray(ref.wheel_x)[::every][:n],
                               atol=1e-9)
    a, a_ref = np.asarray(line.carbody_acc), np.asarray(ref.carbody_acc)[::every][:n]
    assert np.max(np.abs(a - a_ref)) < 1e-3 * np.sqrt(np.mean(a_ref**2))
    f, f_ref = np.asarray(line.wheel_force), np.asarray(ref.wheel_force)[::every][:n]
    assert np.max(np.abs(f - f_ref)) < 0.006 * float(ref.static_wheel_load)
    # the settlement was met: the wheel force swings by kilonewtons over it
    assert np.ptp(f_ref) > 20e3


def test_line_run_refusals_name_the_parameter():
    scn = jt.Scenario(x0=55.0)
    with pytest.raises(ValueError, match="acceleration: the train would stop"):
        simulate_line(scn.replace(acceleration=-40.0), duration=2.5)
    with pytest.raises(ValueError, match="hop must be <="):
        simulate_line(scn, duration=1.0, hop=1.0)
    irr = jt.sample_irregularity(jax.random.PRNGKey(0), 0.0, 200.0)
    with pytest.raises(ValueError, match="irregularity: sampled over"):
        simulate_line(scn.replace(irregularity=irr), duration=2.0)
    far = jt.CosineSettlement(0.01, 10.0, 900.0)
    with pytest.raises(ValueError, match="settlement section"):
        simulate_line(scn.replace(settlement=far), duration=1.0)


@pytest.mark.slow
def test_a_tabulated_quadratic_trajectory_is_the_braking_run():
    """A braking run (0.25 m/s^2, irregular line, a settlement) given as positions at
    20 Hz against the same run from its x0, speed and acceleration: the cubic Hermite
    through the samples and their second-order finite-difference speeds is exact for a
    motion quadratic in time, and so is each hop's cubic, so the runs agree to rounding."""
    track = jt.Track()
    modes, dt = model_resolution(track, "coarse")
    scn = jt.Scenario(settlement=jt.CosineSettlement(0.010, 10.0, 120.0), x0=55.0,
                      acceleration=-0.25)
    lo, hi = line_reach(scn, duration=1.2, dt=dt)
    scn = scn.replace(irregularity=jt.sample_irregularity(jax.random.PRNGKey(2), lo, hi))
    t = np.arange(0.0, 1.6, 0.05)
    x = 55.0 + scn.speed * t - 0.125 * t**2
    ref = simulate_line(scn, duration=1.2, modes=modes, dt=dt)
    tab = simulate_line(scn.replace(x0=0.0, speed=1.0, acceleration=0.0), duration=1.2,
                        modes=modes, dt=dt, trajectory=(t, x))
    np.testing.assert_allclose(np.asarray(tab.wheel_x), np.asarray(ref.wheel_x), atol=1e-9)
    a, a_ref = np.asarray(tab.carbody_acc), np.asarray(ref.carbody_acc)
    assert np.max(np.abs(a - a_ref)) < 1e-9 * np.sqrt(np.mean(a_ref**2))
    with pytest.raises(ValueError, match="trajectory: it covers"):
        simulate_line(scn, duration=2.0, modes=modes, dt=dt, trajectory=(t, x))
    with pytest.raises(ValueError, match="must both increase"):
        simulate_line(scn, duration=1.0, modes=modes, dt=dt, trajectory=(t, x[::-1]))


@pytest.mark.slow
def test_synth_follows_a_speed_profile_from_a_position_file(tmp_path, capsys):
    """``synth --positions``: a speed that swings by 1 m/s about 80 m/s (accelerating and
    braking at up to 1.6 m/s^2, no cubic in time), tabulated at 10 Hz from t = 10 s. The
    record spans the file's rows and its positions are the run's leading wheelset, which
    follows the closed-form motion within 2 mm: 0.2 mm inside (the interpolation's own
    error is 4e-5 m), 1.5 mm in the first and last hops, whose speeds come from one-sided
    differences at the file's ends."""
    t = 10.0 + np.arange(0.0, 2.0001, 0.1)

    def x_of(t):
        s = t - 10.0
        return 60.0 + 80.0 * s + (4.0 / (2.0 * np.pi)) * (1.0 - np.cos(2.0 * np.pi * s / 4.0))

    path = tmp_path / "run.csv"
    path.write_text("time_s,position_m\n" + "".join(f"{a:.17g},{b:.17g}\n" for a, b in
                                                    zip(t, x_of(t))))
    out = tmp_path / "rec.csv"
    assert main(["synth", "--positions", str(path), "--resolution", "coarse",
                 "--centre-m", "140", "--out", str(out)]) == 0
    assert "following" in capsys.readouterr().out
    rec = read_record(out)
    assert rec.time[0] == pytest.approx(10.0) and rec.time[-1] == pytest.approx(12.0)
    error = np.abs(rec.position - x_of(rec.time))
    assert np.max(error) < 2e-3
    assert np.max(error[(rec.time > 10.3) & (rec.time < 11.7)]) < 3e-4
    # the settlement at 140 m was met: the car body swings over it
    assert np.ptp(rec.acc) > 0.05
    bad = tmp_path / "bad.csv"
    for args, text, message in [
            (["--line-m", "100"], None, "leave out --line-m"),
            ([], "time_s,x\n0,1\n1,2\n", "missing the column(s) position_m"),
            ([], "time_s,position_m\n0,1\n1,3\n2,2\n", "row 4")]:
        if text is not None:
            bad.write_text(text)
        source = path if text is None else bad
        assert main(["synth", "--positions", str(source), *args, "--out", str(out)]) == 2
        assert message in capsys.readouterr().err


def test_line_runs_refuse_float32():
    """Line coordinates of kilometres need float64; the library does not switch it on."""
    import subprocess
    import sys

    code = ("import jaxtrack as jt\nfrom jaxtrack.line import simulate_line\n"
            "try:\n    simulate_line(jt.Scenario(x0=55.0), duration=0.5)\n"
            "except ValueError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert "needs float64" in out.stdout, out.stderr
