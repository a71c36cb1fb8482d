"""Scenarios as one pytree, perfect contact as a transformation, and the train of N cars."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.scenario import layout_for
from jaxtrack.summary import car_summaries, dynamic_summary, leading_wheel_summary

TRACK = jt.Track().centred_on(70.0)
SETTLED = jt.CosineSettlement(0.010, 10.0, 70.0)
SHORT = dict(duration=0.1)


def test_perfect_contact_is_the_settlement_on_the_rail_over_a_level_bilateral_subgrade():
    s = jt.Scenario(TRACK, jt.Vehicle(), SETTLED, x0=60.0)
    p = s.perfect_contact()
    assert isinstance(p.contact, jt.contact.Bilateral)
    assert isinstance(p.settlement, jt.UniformSettlement) and float(p.settlement.depth) == 0.0
    x = jnp.linspace(60.0, 80.0, 41)
    np.testing.assert_allclose(np.asarray(p.irregularity(x)), np.asarray(SETTLED(x)))
    assert p.section == SETTLED.section
    # the transformed run: the rail follows the settlement, the track under it stays level
    r = jt.simulate(p, **SHORT)
    assert r.scenario.section == SETTLED.section
    assert float(jnp.max(jnp.abs(r.subgrade_field))) > 0  # a bilateral subgrade carries it all
    lead = leading_wheel_summary(r)  # needs only the result
    assert set(lead) == {"unloading_kN", "peak_kN", "rail_before_section_mm", "rail_at_centre_mm"}


@pytest.mark.slow
def test_the_paired_runs_are_the_plain_ones_in_one_structure():
    """with_perfect_contact: the run and its comparison share one pytree structure (so one
    compiled program), and give what the scenario and perfect_contact() give, for the exact
    and the smooth law, with and without irregularity."""
    irr = jt.sample_irregularity(jax.random.PRNGKey(0), TRACK.x_start, TRACK.x_end)
    for law, irregularity in ((jt.ExactContact(), None), (jt.SmoothContact(1e-5), irr)):
        s = jt.Scenario(TRACK, jt.Vehicle(), SETTLED, x0=60.0, contact=law,
                        irregularity=irregularity)
        run, comparison = s.with_perfect_contact()
        assert jax.tree_util.tree_structure(run) == jax.tree_util.tree_structure(comparison)
        for paired, plain in ((run, s), (comparison, s.perfect_contact())):
            a, b = jt.simulate(paired, **SHORT), jt.simulate(plain, **SHORT)
            for name in ("wheel_force", "carbody_acc", "rail_field", "subgrade_field"):
                np.testing.assert_allclose(np.asarray(getattr(a, name)),
                                           np.asarray(getattr(b, name)), rtol=1e-12,
                                           atol=1e-12 * float(jnp.max(jnp.abs(getattr(b, name)))))
    with pytest.raises(ValueError, match="needs a settlement with an amplitude"):
        jt.Scenario(TRACK, jt.Vehicle(), jt.UniformSettlement(0.001)).with_perfect_contact()


@pytest.mark.slow
def test_scenario_is_a_pytree_that_jit_vmap_and_grad_take_as_it_is():
    s = jt.Scenario(TRACK, jt.Vehicle(), SETTLED, x0=60.0)
    leaves, tree = jax.tree_util.tree_flatten(s)
    assert jax.tree_util.tree_unflatten(tree, leaves) == s

    def peak(scenario):
        return jnp.max(jt.simulate(scenario, duration=0.05).wheel_force)

    plain = float(peak(s))
    assert float(jax.jit(peak)(s)) == pytest.approx(plain, rel=1e-9)
    g = jax.grad(peak)(s)  # a scenario of derivatives, leaf by leaf
    assert isinstance(g, jt.Scenario) and float(g.settlement.amplitude) != 0.0
    batch = jax.vmap(lambda a: peak(s.replace(settlement=dataclasses.replace(SETTLED,
                                                                             amplitude=a))))
    np.testing.assert_allclose(np.asarray(batch(jnp.array([0.0, 0.010]))),
                               [float(peak(s.replace(settlement=jt.UniformSettlement(0.0)))),
                                plain], rtol=1e-9)


def test_results_carry_their_inputs():
    st = jt.solve_static(TRACK, SETTLED)
    assert st.track == TRACK and st.settlement_profile == SETTLED
    r = jt.simulate(jt.Scenario(TRACK, jt.Vehicle(), SETTLED, x0=60.0), **SHORT)
    assert r.scenario.track == TRACK and r.scenario.settlement == SETTLED


def test_a_train_of_one_car_is_the_car():
    """The same run through the Train interface: equal to round-off (here exactly)."""
    car = jt.simulate(jt.Scenario(TRACK, jt.Vehicle(), SETTLED, x0=60.0), **SHORT)
    one = jt.simulate(jt.Scenario(TRACK, jt.Train.of(1), SETTLED, x0=60.0), **SHORT)
    np.testing.assert_allclose(np.asarray(one.wheel_force), np.asarray(car.wheel_force),
                               rtol=1e-12)
    np.testing.assert_allclose(np.asarray(one.carbody_acc)[:, 0], np.asarray(car.carbody_acc),
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.asarray(one.carbody_acc_bogie)[:, 0],
                               np.asarray(car.carbody_acc_bogie), rtol=1e-12, atol=1e-15)
    # the read-out at any car-body point: at the floor arm over the front bogie it is the
    # over-bogie series, for the car and the train's car 0
    arm = float(jt.Vehicle().floor_arms()[0])
    np.testing.assert_allclose(np.asarray(car.carbody_acc_at(arm)),
                               np.asarray(car.carbody_acc_bogie)[:, 0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.asarray(one.carbody_acc_at(arm, 0)),
                               np.asarray(car.carbody_acc_at(arm)), rtol=1e-12, atol=1e-15)
    assert one.carbody_acc_at(arm).shape == (one.t.size, 1)
    with pytest.raises(ValueError, match="car 0 only"):
        car.carbody_acc_at(arm, 1)


@pytest.fixture(scope="module")
def three():
    train = jt.Train.of(3)
    track, x0, centre = layout_for(train, 10.0)
    return train, track, x0, centre


def test_train_layout_puts_every_wheelset_on_the_track(three):
    train, track, x0, centre = three
    offsets = np.asarray(train.wheel_offsets())
    # CRH3: the cars' leading wheelsets 24.775 m apart, 17.5 m bogie centres, 2.5 m wheelbase
    np.testing.assert_allclose(offsets[[0, 4, 8]], [0.0, -24.775, -49.55])
    np.testing.assert_allclose(offsets[:4], [0.0, -2.5, -17.5, -20.0])
    assert x0 + offsets.min() >= track.x_start + 10.0 - 1e-9
    assert centre - x0 == pytest.approx(70.0 - 32.5)  # the paper's approach
    assert layout_for(jt.Vehicle(), 10.0)[1:] == (32.5, 70.0)  # one car: the paper's layout


def test_standing_train_stays_in_equilibrium(three):
    """Three cars at rest: every wheel keeps its static load (the train's weight shared
    over 12 wheels) and no car body moves."""
    train, track, x0, _ = three
    r = jt.simulate(jt.Scenario(track, train, None, speed=1e-6, x0=x0), **SHORT)
    loads = np.asarray(r.static_wheel_load)
    assert loads.shape == (12,)
    assert loads.sum() == pytest.approx(float(train.total_mass) * 9.81, rel=1e-12)
    np.testing.assert_allclose(np.asarray(r.wheel_force), np.broadcast_to(loads, r.wheel_force.shape), rtol=1e-7)
    assert float(jnp.max(jnp.abs(r.carbody_acc))) < 1e-6
    assert r.carbody_acc.shape == (r.t.size, 3) and r.carbody_acc_bogie.shape == (r.t.size, 3, 2)


@pytest.mark.slow
def test_train_over_the_settlement_cars_coupled_only_through_the_track(three):
    """The leading car meets the settlement first and the cars are coupled only through the
    track (no car-car terms in the vehicle equations); the summaries cover every car."""
    train, track, x0, centre = three
    s = jt.CosineSettlement(0.010, 10.0, centre)
    r = jt.simulate(jt.Scenario(track, train, s, x0=x0), duration=0.6)
    cars = car_summaries(r)
    assert [c["car"] for c in cars] == [1, 2, 3]
    over_train = dynamic_summary(r)
    assert over_train["max_wheel_force_kN"] == pytest.approx(max(c["max_wheel_force_kN"]
                                                                 for c in cars))
    # in 0.6 s the leading car's front bogie crosses the section (its leading wheelset enters
    # at 0.39 s), while the third car's leading wheelset, 49.55 m behind, would enter at
    # 0.98 s: that car still rides as on a level track
    assert cars[0]["max_carbody_acc_bogie_m_s2"] > 0.5
    assert cars[2]["max_carbody_acc_bogie_m_s2"] < 0.05 * cars[0]["max_carbody_acc_bogie_m_s2"]
    # the Jacobian of the train's accelerations is block diagonal: no car-car coupling
    z = jnp.zeros(train.n_dof)
    J = np.asarray(jax.jacfwd(lambda q: train.accelerations(q, z, jnp.zeros(12)))(z))
    for k in range(3):
        off = np.delete(J[10 * k:10 * k + 10], np.s_[10 * k:10 * k + 10], axis=1)
        assert np.all(off == 0)


@pytest.mark.slow
def test_the_vehicle_follows_a_braking_motion():
    """x(t) = x0 + v t + a t^2/2 + j t^3/6 for the leading wheelset, the others behind it."""
    modes = jt.ModeCounts(rail=120, slab=6, base=60)
    s = jt.Scenario(TRACK, jt.Vehicle(), SETTLED, x0=60.0, acceleration=-2.0, jerk=0.3)
    r = jt.simulate(s, modes=modes, duration=0.1)
    t = np.asarray(r.t)[:, None]
    v = 300 / 3.6
    expected = 60.0 + v * t - t**2 + 0.05 * t**3 + np.asarray(jt.Vehicle().wheel_offsets())
    np.testing.assert_allclose(np.asarray(r.wheel_x), expected, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="the train would stop at t = 0.05 s"):
        jt.simulate(s.replace(speed=1.0, acceleration=-20.0, jerk=0.0), modes=modes,
                    duration=0.1)

    def energy(a):
        r = jt.simulate(s.replace(acceleration=a), modes=modes, duration=0.1)
        return jnp.sum(r.carbody_acc_bogie**2)

    h = 0.05
    fd = (energy(-2.0 + h) - energy(-2.0 - h)) / (2 * h)
    assert float(jax.grad(energy)(-2.0)) == pytest.approx(float(fd), rel=1e-3)
