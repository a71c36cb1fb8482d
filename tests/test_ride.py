"""Vehicle presets, the over-bogie measuring points and the ride metrics of the standards."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _scenarios import run

import jaxtrack as jt
from jaxtrack import metrics, ride
from jaxtrack.sweep import ACC_LIMIT_METRIC, DEFAULT_LIMITS, SweepResult, settlement_limits
from jaxtrack.vehicle import vehicle_accelerations, vehicle_static_state

G = 9.81


def test_presets_differ_only_in_the_two_dampers():
    a, b = jt.Vehicle.crh3(), jt.Vehicle.crh3_table1()
    assert jt.Vehicle() == a
    fa, fb = dataclasses.asdict(a), dataclasses.asdict(b)
    assert {k for k in fa if fa[k] != fb[k]} == {"primary_damping", "secondary_damping"}
    # Table 1 as printed: Cpz = 1.96e5, Csz = 1.96e4 N s/m; the default exchanges them
    assert (b.primary_damping, b.secondary_damping) == (1.96e5, 1.96e4)
    assert (a.primary_damping, a.secondary_damping) == (1.96e4, 1.96e5)
    assert jt.vehicle_preset("crh3-table1") == b
    with pytest.raises(ValueError, match="vehicle must be one of crh3, crh3-table1"):
        jt.vehicle_preset("crh2")


def test_bogie_bounce_damping_ratio_of_the_presets():
    """Bogie bounce on its two primary suspensions: zeta = 2c / (2 sqrt(2k m)).

    Table 1 as printed gives ~3.2 (overdamped: the evidence of the misprint),
    the default ~0.32."""
    for v, expected in ((jt.Vehicle.crh3_table1(), 3.19), (jt.Vehicle.crh3(), 0.319)):
        k, c, m = 2 * v.primary_stiffness, 2 * v.primary_damping, v.bogie_mass
        assert c / (2 * np.sqrt(k * m)) == pytest.approx(expected, rel=0.01)


def test_floor_point_acceleration_of_a_rigid_car_body():
    """Front bogie 1 mm down, the rest in equilibrium: the front secondary spring unloads by
    k * 1 mm, and a rigid body's point at a from the centre accelerates by
    dF (1/m + lc a / J), a = lc - 1 m (GB/T 5599's point)."""
    v = jt.Vehicle()
    z = vehicle_static_state(v, jnp.zeros(4)).at[2].add(1e-3)
    acc = vehicle_accelerations(v, z, jnp.zeros(10), jnp.full(4, v.static_wheel_load))
    lc = 0.5 * v.bogie_distance
    arms = np.asarray(jt.vehicle.floor_arms(v))
    np.testing.assert_allclose(arms, [lc - 1.0, -(lc - 1.0)])
    floor = float(acc[0]) + arms * float(acc[1])
    dF = v.secondary_stiffness * 1e-3
    expected = dF * (1 / v.car_mass + lc * arms / v.car_pitch_inertia)
    np.testing.assert_allclose(floor, expected, rtol=1e-12)
    assert floor[0] > floor[1]  # the end over the displaced bogie moves most


@pytest.fixture(scope="module")
def short_run():
    """The leading bogie from x = 60 m into the paper's settlement (0.15 s)."""
    track = jt.Track().centred_on(70.0)
    return run(track, jt.Vehicle(), jt.CosineSettlement(0.010, 10.0, 70.0), x0=60.0,
                       duration=0.15)


def test_over_bogie_acceleration_is_centre_plus_arm_times_pitch(short_run):
    r = short_run
    arm = 0.5 * 17.5 - 1.0  # Table 1's bogie distance, 1 m inboard
    a, p = np.asarray(r.carbody_acc), np.asarray(r.carbody_pitch_acc)
    np.testing.assert_allclose(np.asarray(r.carbody_acc_bogie), np.stack([a + arm * p,
                                                                          a - arm * p], 1),
                               rtol=1e-12, atol=1e-15)
    assert float(metrics.peak_carbody_acc(r, point="bogie")) == pytest.approx(
        np.abs(np.stack([a + arm * p, a - arm * p])).max(), rel=1e-12)
    smooth = float(metrics.peak_carbody_acc(r, smooth=True, point="bogie"))
    exact = float(metrics.peak_carbody_acc(r, point="bogie"))
    assert exact <= smooth <= exact + metrics.ACC_SCALE * np.log(4 * a.size)


def _sine(amplitude, f, n=10_000, dt=1e-3):
    t = dt * np.arange(n)
    return amplitude * np.sin(2 * np.pi * f * t)


@pytest.mark.parametrize("f, F", [(2.0, 0.325 * 4.0), (10.0, 400.0 / 100.0), (25.0, 1.0)])
def test_sperling_index_of_a_sine(f, F):
    """W = 7.08 (A^3 F(f) / f)^(1/10), A in g; F from GB/T 5599's three branches.
    The frequencies sit on the record's spectral lines (10 s at 1 kHz)."""
    A = 0.5  # m/s^2
    W = float(ride.sperling_index(_sine(A, f), 1e-3))
    assert W == pytest.approx(7.08 * ((A / G) ** 3 * F / f) ** 0.1, rel=1e-9)


def test_sperling_index_combines_lines_and_ignores_out_of_band():
    a1, a2 = _sine(0.3, 2.0), _sine(0.6, 10.0)
    w1, w2 = (float(ride.sperling_index(a, 1e-3)) for a in (a1, a2))
    both = float(ride.sperling_index(a1 + a2, 1e-3))
    assert both == pytest.approx((w1**10 + w2**10) ** 0.1, rel=1e-9)
    # out of band, only the FFT's round-off (~1e-16 m/s^2) is left, and W ~ A^0.3
    assert float(ride.sperling_index(_sine(1.0, 0.2), 1e-3)) < 1e-3  # below 0.5 Hz
    assert float(ride.sperling_index(_sine(1.0, 45.0), 1e-3)) < 1e-3  # above 40 Hz
    assert float(ride.sperling_index(_sine(1.0, 2.0), 1e-3)) > 2.0


# ISO 2631-1:1997 Table 3, Wk (x 1000): 418 at 0.5 Hz, 482 at 1, 531 at 2, 1036 at 8,
# 768 at 16, 405 at 31.5 Hz
WK_TABLE = [(0.5, 0.418), (1.0, 0.482), (2.0, 0.531), (8.0, 1.036), (16.0, 0.768),
            (31.5, 0.405)]


@pytest.mark.parametrize("f, wk", WK_TABLE)
def test_wk_weighting_matches_the_standards_table(f, wk):
    assert float(ride.wk_weighting(f)) == pytest.approx(wk, abs=1e-3)  # three digits


@pytest.mark.parametrize("f, wk", [(1.0, 0.482), (8.0, 1.036), (16.0, 0.768)])
def test_weighted_rms_of_a_sine(f, wk):
    """A sine of amplitude A: r.m.s. A / sqrt(2), weighted by the table's Wk(f)."""
    assert float(ride.weighted_rms(_sine(0.8, f), 1e-3)) == pytest.approx(
        wk * 0.8 / np.sqrt(2), rel=2e-3)


def test_band_pass_keeps_the_band_and_is_zero_phase():
    dt = 1e-3
    low, high = _sine(1.0, 3.0, 40_000), _sine(1.0, 30.0, 40_000)
    y = np.asarray(ride.band_pass(low + high, dt, "en14363"))
    mid = slice(10_000, 30_000)  # 10 s from the ends, where the cut-off sine's transient lives
    # order-4 Butterworth magnitudes: 3 Hz inside 0.4-10 Hz, 30 Hz three times the edge
    g_low = 1 / np.sqrt(1 + (3 / 10) ** 8) * (3 / 0.4) ** 4 / np.sqrt(1 + (3 / 0.4) ** 8)
    g_high = 1 / np.sqrt(1 + 3.0**8) * (30 / 0.4) ** 4 / np.sqrt(1 + (30 / 0.4) ** 8)
    np.testing.assert_allclose(y[mid], g_low * low[mid] + g_high * high[mid], atol=1e-3)
    assert ride.FILTERS["en14363"] == (0.4, 10.0)
    with pytest.raises(ValueError, match="band must be one of en14363, gb5599"):
        ride.band_pass(low, dt, "iso")
    with pytest.raises(ValueError, match="Nyquist"):
        ride.band_pass(low, dt, (0.5, 800.0))


def test_ride_metric_gradients_match_finite_differences():
    """d/dA of W and of the weighted r.m.s. for A sin(2 pi f t) + a fixed second line."""
    base, other = _sine(1.0, 4.0, 2000), _sine(0.2, 12.0, 2000)

    def metrics_of(a):
        x = a * base + other
        return jnp.stack([ride.sperling_index(x, 1e-3), ride.weighted_rms(x, 1e-3),
                          jnp.max(ride.band_pass(x, 1e-3, "en14363"))])

    a0, h = 0.7, 1e-6
    grad = np.asarray(jax.jacfwd(metrics_of)(a0))
    fd = (np.asarray(metrics_of(a0 + h)) - np.asarray(metrics_of(a0 - h))) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-6)
    # a silent record: finite gradients, no NaN from the roots
    for fn in (ride.sperling_index, ride.weighted_rms):
        g = jax.grad(lambda x, fn=fn: fn(x, 1e-3))(jnp.zeros(100))
        assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.slow
def test_run_metric_gradients_match_finite_differences():
    """Through the whole run: the over-bogie peak (smooth), W and the weighted r.m.s., with
    respect to the settlement amplitude (step 1e-6 x value; tolerance 2e-4 relative, as for
    the other run gradients)."""
    track = jt.Track().centred_on(70.0)
    contact = jt.SmoothContact(1e-6)

    def out(a):
        r = run(track, jt.Vehicle(), jt.CosineSettlement(a, 10.0, 70.0), x0=60.0,
                        duration=0.12, contact=contact)
        return jnp.stack([metrics.peak_carbody_acc(r, smooth=True, point="bogie"),
                          metrics.sperling_index(r), metrics.weighted_rms_acc(r)])

    a0 = 0.010
    grad = np.asarray(jax.jacfwd(out)(a0))
    h = 1e-6 * a0
    fd = (np.asarray(out(a0 + h)) - np.asarray(out(a0 - h))) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=2e-4)
    assert np.all(grad > 0)  # a deeper settlement shakes the car more


def test_limit_map_judges_the_over_bogie_acceleration():
    """Centre 0.5 m/s^2 everywhere (passes 1.3); over the bogies 1.0, 1.2, 1.4, 1.6: the
    default limit falls between the 2nd and 3rd amplitude, at 1.3."""
    assert DEFAULT_LIMITS[ACC_LIMIT_METRIC] == 1.3 and ACC_LIMIT_METRIC == "max_carbody_acc_bogie"
    a = np.array([0.004, 0.006, 0.008, 0.010])
    shape = (1, 1, 4)
    res = SweepResult(a, np.array([10.0]), np.array([83.3]), {
        "max_carbody_acc": np.full(shape, 0.5),
        "max_carbody_acc_bogie": np.array([1.0, 1.2, 1.4, 1.6]).reshape(shape),
        "max_unloading_rate": np.full(shape, 0.1)}, 1.0, 0.0)
    amp, status = settlement_limits(res)
    assert status[0, 0] == 0
    assert amp[0, 0] == pytest.approx(0.007, rel=1e-12)
