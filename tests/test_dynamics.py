"""The coupled dynamics against statics, its own convergence, and the plain call."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _scenarios import run

import jaxtrack as jt
from jaxtrack._pytree import pytree_dataclass

TRACK = jt.Track()
VEHICLE = jt.Vehicle()
SETTLED = jt.CosineSettlement(0.010, 10.0, 70.0)


def test_vehicle_standing_on_the_track_does_not_move():
    """From the modal static state, at (almost) zero speed nothing happens: no start transient."""
    _assert_standing_still(run(TRACK, VEHICLE, None, speed=1e-6, duration=0.1))


def _assert_standing_still(r):
    np.testing.assert_allclose(np.asarray(r.wheel_force), float(r.static_wheel_load), rtol=1e-7)
    assert float(jnp.max(jnp.abs(r.carbody_acc))) < 1e-6


@pytest.mark.parametrize("contact", [jt.ExactContact(),
                                     pytest.param(jt.SmoothContact(1e-6), marks=pytest.mark.slow)])
def test_vehicle_standing_on_the_settled_track_does_not_move(contact):
    """The same over a settlement the track has lost contact with: the modal static
    state is the equilibrium of the equations of motion, contact set included."""
    r = run(TRACK, VEHICLE, SETTLED, speed=1e-6, duration=0.05, contact=contact)
    assert int(r.result) == 0
    _assert_standing_still(r)
    assert np.sum(np.asarray(r.subgrade_field[0]) == 0.0) > 10  # contact lost over the basin


def test_undisturbed_track_keeps_the_static_load():
    """At 300 km/h on level track the wheel force stays at 66.2 kN but for the
    fastener-passing ripple (v / 0.625 m = 133 Hz, a few per cent)."""
    r = run(TRACK, VEHICLE, None, duration=0.1)
    p = np.asarray(r.wheel_force)[200:]  # after the 20 ms start from rest at speed
    p0 = float(r.static_wheel_load)
    assert abs(p.mean() / p0 - 1) < 0.005
    assert np.max(np.abs(p / p0 - 1)) < 0.05
    assert float(jnp.max(jnp.abs(r.carbody_acc))) < 0.01


@pytest.mark.slow
def test_slow_load_reproduces_the_static_deflection():
    """A vehicle creeping at 1 m/s: rail deflection under the wheels vs the static
    flexibility solve with the four wheel loads there.

    The sine series of a point load converges slowly at the load (terms ~ 1/k^4 in
    the deflection, but the wheel sits on the peak): measured 1.3 % low with the
    default 240 rail modes, 0.6 % with 480. Tolerance 1.5 %, and the error must
    shrink with more modes.
    """
    errors = []
    # 480 rail modes reach 5.3 kHz: the stability check asks for dt <= 6e-5 s
    for modes, dt in ((None, 1e-4), (jt.ModeCounts(rail=480, slab=8, base=120), 5e-5)):
        r = run(TRACK, VEHICLE, None, speed=1.0, duration=0.05, modes=modes, dt=dt)
        xw = np.asarray(r.wheel_x[-1])
        st = jt.solve_static(TRACK, rail_loads_x=xw, rail_loads=np.full(4, float(r.static_wheel_load)))
        z_static = np.asarray(jt.rail_deflection_at(st, xw))
        errors.append(np.max(np.abs(np.asarray(r.rail_under_wheel[-1]) / z_static - 1)))
    assert errors[0] < 0.015
    assert errors[1] < 0.6 * errors[0]


def test_settled_static_state_matches_flexibility_solve():
    """The modal model's own equilibrium on the settled track (t = 0) vs the flexibility method."""
    r = run(TRACK, VEHICLE, SETTLED, duration=0.1, field_every=20)
    xw = np.asarray(r.wheel_x[0])
    st = jt.solve_static(TRACK, SETTLED, rail_loads_x=xw, rail_loads=np.full(4, float(r.static_wheel_load)))
    z = np.asarray(r.rail_field[0])
    np.testing.assert_allclose(z, np.asarray(st.z_rail), atol=0.01 * np.max(np.abs(st.z_rail)))


def test_jit_matches_plain_call_and_smooth_matches_exact():
    kw = dict(duration=0.1, x0=66.0)  # the leading wheelset crosses the centre
    plain = run(TRACK, VEHICLE, SETTLED, **kw)

    @jax.jit
    def jitted(amplitude):
        return run(TRACK, VEHICLE, jt.CosineSettlement(amplitude, 10.0, 70.0), **kw).wheel_force

    np.testing.assert_allclose(np.asarray(jitted(0.010)), np.asarray(plain.wheel_force), rtol=1e-9)
    smooth = run(TRACK, VEHICLE, SETTLED, contact=jt.SmoothContact(1e-7), **kw)
    np.testing.assert_allclose(np.asarray(smooth.wheel_force), np.asarray(plain.wheel_force),
                               rtol=0.005)


def test_the_plain_call_s_condensed_initial_state_is_the_traced_one_s():
    """A plain ``simulate`` solves the modal static state condensed onto the base modes from
    full contact; traced and vmapped runs keep the flexibility-started full solve (the
    condensation deadlocked jaxlib's CPU runtime under vmap). Both give one state and a
    converged contact iteration: over the paper's settlement with the car beside it, and
    with a wheelset over a deeper, shorter one under the smooth law."""
    from jaxtrack.dynamics import initial_state

    for scenario in (jt.Scenario(TRACK, VEHICLE, SETTLED),
                     jt.Scenario(TRACK, VEHICLE, jt.CosineSettlement(0.015, 8.0, 70.0), x0=66.0,
                                 contact=jt.SmoothContact(1e-6))):
        scenario = scenario.replace(hertz=scenario.wheel_rail)
        modes = TRACK.default_modes()
        (a, ra), (b, rb) = (initial_state(scenario, modes=modes, condensed=c)
                            for c in (True, False))
        assert int(ra) == int(rb) == 0
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0,
                                   atol=1e-11 * float(jnp.max(jnp.abs(b))))


def test_time_step_past_stability_limit_is_refused():
    with pytest.raises(ValueError, match=r"dt = 0.0005 s is past the stability limit .* dt must lie in \(0, 0.000"):
        run(TRACK, VEHICLE, SETTLED, dt=5e-4, duration=0.05)


def test_the_highest_mode_is_the_full_eigendecomposition_s():
    """The time-step check's Lanczos iteration gives the largest eigenvalue and its
    eigenvector as numpy's full ``eigh`` does: on matrices whose top eigenvalues are 2.5 %
    apart (as the paper's model's), 1e-6 apart, and equal (then any unit vector of that
    eigenspace: the residual is checked), on a spectrum that reaches the negative, and
    where the iteration must run to the full dimension (a 3 x 3 and a diagonal matrix)."""
    from jaxtrack.stability import _highest_mode

    rng = np.random.default_rng(1)
    n = 200
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    for top2 in (0.975, 1 - 1e-6, 1.0):
        lam = np.concatenate([rng.uniform(-0.5, 0.9, n - 2), [top2, 1.0]]) * 4e7
        A = (Q * lam) @ Q.T
        w2, u = _highest_mode(A)
        assert abs(w2 - 4e7) <= 1e-10 * 4e7, top2
        assert np.linalg.norm(A @ u - w2 * u) <= 1e-5 * 4e7 * (top2 < 1.0) + 1e-6 * 4e7
        if top2 == 0.975:  # a simple eigenvalue: the vector itself, up to its sign
            assert abs(abs(u @ Q[:, -1]) - 1.0) < 1e-10
    for A in (np.array([[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 4.0]]), np.diag([3.0, 1.0, 2.0])):
        w2, u = _highest_mode(A)
        ref, vecs = np.linalg.eigh(A)
        assert abs(w2 - ref[-1]) < 1e-12 * ref[-1] and abs(abs(u @ vecs[:, -1]) - 1) < 1e-12


def test_the_time_step_check_s_top_mode_is_the_dense_linearisation_s(monkeypatch):
    """The time-step check's matrix-free Lanczos iteration (JVP products with the
    linearised model, no Jacobian formed) gives the highest frequency and its damping ratio
    that the full Jacobians and numpy's dense ``eigh`` give: the paper's model standing on
    the settled track, contact lost over the basin. Too few steps to converge, it falls
    back to the dense way, with the same answer."""
    from jaxtrack import stability
    from jaxtrack.dynamics import initial_state
    from jaxtrack.integrator import zhai_stability_limit
    from jaxtrack.stability import _top_mode, check_time_step, linearised

    scenario = jt.Scenario(TRACK, VEHICLE, SETTLED)
    scenario = scenario.replace(hertz=scenario.wheel_rail)
    modes = TRACK.default_modes()
    X0, _ = initial_state(scenario, modes=modes)
    K, C, m, _ = (np.asarray(a) for a in linearised(scenario, X0, modes=modes))
    s = 1.0 / np.sqrt(m)
    Ks, Cs = (s[:, None] * A * s[None, :] for A in (K, C))
    lam, vecs = np.linalg.eigh(0.5 * (Ks + Ks.T))
    w_ref, top = np.sqrt(lam[-1]), vecs[:, -1]
    zeta_ref = float(top @ Cs @ top) / (2.0 * w_ref)
    w_max, zeta, dt_max = check_time_step(scenario, modes=modes, dt=1e-4, X0=X0)
    assert w_max == pytest.approx(w_ref, rel=1e-10)
    assert zeta == pytest.approx(zeta_ref, rel=1e-6)
    assert dt_max == pytest.approx(zhai_stability_limit(zeta_ref) / w_ref, rel=1e-6)
    # and it is the Lanczos result, converged, not the dense fallback's
    level, at_rest = stability._at_rest(scenario)
    w2, _, residual = (float(v) for v in _top_mode(level, at_rest, X0, modes=modes, steps=80))
    assert residual <= 1e-8 * w2 and w2 == pytest.approx(lam[-1], rel=1e-10)
    monkeypatch.setattr(stability, "LANCZOS_STEPS", 3)
    w2, _, residual = (float(v) for v in _top_mode(level, at_rest, X0, modes=modes, steps=3))
    assert residual > 1e-8 * w2
    again = check_time_step(scenario, modes=modes, dt=1e-4, X0=X0)
    np.testing.assert_allclose(again, (w_max, zeta, dt_max), rtol=1e-8)


def test_the_time_step_check_compiles_once_per_track_and_vehicle():
    """The check's model keeps of the settlement and the irregularity only what the model
    at t = 0 reads of them (the end line, the subgrade springs' offsets, the rail under the
    wheels): its accelerations and their derivatives along random state and velocity
    directions are the full model's, for a sum of cosines with a random irregularity and
    a free-form profile alike, and the check compiles no new program for a profile of
    another structure."""
    from jaxtrack import stability
    from jaxtrack.dynamics import DEFAULT_DT, Model, initial_state

    modes = TRACK.default_modes()

    @jax.jit
    def both(scenarios, X0, dX):
        def derivatives(model):
            def accel(X, V):
                return model.accel(X, V, 0)[0]

            return (accel(X0, dX), jax.jvp(lambda X: accel(X, dX), (X0,), (dX,))[1],
                    jax.jvp(lambda V: accel(X0, V), (dX,), (dX,))[1])

        return [[derivatives(m) for m in (Model(s, modes, DEFAULT_DT),
                                          stability._model(*stability._at_rest(s), modes))]
                for s in scenarios]

    settled = jt.Scenario(TRACK, VEHICLE, SETTLED)
    stability.check_time_step(settled, modes=modes, dt=1e-4)
    programs = stability._top_mode._cache_size()
    # any state will do; the settled one (compiled for the check above) has contact lost
    # over the basin and wheels seated on the rail
    X0, _ = initial_state(settled.replace(hertz=settled.wheel_rail), modes=modes,
                          condensed=True)
    dX = 1e-4 * jax.random.normal(jax.random.PRNGKey(4), X0.shape)
    rail = jt.sample_irregularity(jax.random.PRNGKey(3), TRACK.x_start, TRACK.x_end)
    two = jt.SettlementSum((SETTLED, jt.CosineSettlement(0.004, 8.0, 95.0)))
    free = jt.FreeFormSettlement(jnp.linspace(0.002, 0.012, 7), start=55.0, stop=85.0)
    scenarios = [settled.replace(settlement=two, irregularity=rail, hertz=settled.wheel_rail),
                 settled.replace(settlement=free, hertz=settled.wheel_rail)]
    for scenario, (full, canonical) in zip(scenarios, both(scenarios, X0, dX)):
        for want, got in zip(full, canonical):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())
        stability.check_time_step(scenario, modes=modes, dt=1e-4, X0=X0)
    assert stability._top_mode._cache_size() == programs


def test_a_remembered_time_step_check_is_the_check(tmp_path, monkeypatch):
    """With ``remember_checks`` (as the CLI sets it), a second check of the same model reads
    the first one's result instead of computing the highest mode again, and still refuses a
    dt past that mode's limit; another model (a deeper settlement) is computed afresh."""
    from jaxtrack import stability

    monkeypatch.setattr(stability, "_REMEMBERED", {"directory": None})  # restored after
    stability.remember_checks(tmp_path)
    scenario, modes = jt.Scenario(TRACK, VEHICLE, SETTLED), TRACK.default_modes()
    first = stability.check_time_step(scenario, modes=modes, dt=1e-4)
    assert len(list(tmp_path.glob("time-step-*.json"))) == 1

    def computed(*args, **kw):
        raise AssertionError("the highest mode was computed again")

    monkeypatch.setattr(stability, "_highest_frequency", computed)
    assert stability.check_time_step(scenario, modes=modes, dt=1e-4) == first
    with pytest.raises(ValueError, match="past the stability limit"):
        stability.check_time_step(scenario, modes=modes, dt=1.01 * first[2])
    deeper = jt.Scenario(TRACK, VEHICLE, jt.CosineSettlement(0.015, 10.0, 70.0))
    with pytest.raises(AssertionError, match="computed again"):
        stability.check_time_step(deeper, modes=modes, dt=1e-4)

    @pytree_dataclass
    class Outside(jt.Vehicle):  # a user's class: its code is not in the digest
        pass

    with pytest.raises(AssertionError, match="computed again"):
        stability.check_time_step(jt.Scenario(TRACK, Outside(), SETTLED), modes=modes, dt=1e-4)


def test_bad_dynamic_input():
    with pytest.raises(ValueError, match=r"duration: the leading wheelset would leave the track"):
        run(TRACK, VEHICLE, SETTLED, duration=2.0)
    # 1.481 s at 81 m/s ends at 152.46 m, but padded to whole 20-step blocks (1.482 s) at
    # 152.54 m, past the track end (152.5 m): the padded steps would run off the modes
    with pytest.raises(ValueError, match=r"padded to whole blocks .* duration must be <= 1.48 s"):
        run(TRACK, VEHICLE, SETTLED, speed=81.0, duration=1.481)
    with pytest.raises(ValueError, match=r"speed must lie in \(0, inf\) m/s"):
        run(TRACK, VEHICLE, SETTLED, speed=-1.0)
    # a run that ends at the track end by construction, its speed off by round-off (as one
    # estimated from a record's positions): on the track; a millimetre past it is not
    from jaxtrack.dynamics import END_TOLERANCE, plan_run

    plan = plan_run(TRACK, VEHICLE, x0=40.0, speed=80.0, dt=1e-4, duration=1.0, check=False)
    exact = (TRACK.x_end - 40.0) / plan.covered
    plan_run(TRACK, VEHICLE, x0=40.0, speed=exact * (1 + 1e-15), dt=1e-4, duration=1.0)
    assert END_TOLERANCE < 1e-3
    with pytest.raises(ValueError, match="would leave the track"):
        plan_run(TRACK, VEHICLE, x0=40.0, speed=exact + 1e-3 / plan.covered, dt=1e-4,
                 duration=1.0)
    with pytest.raises(ValueError, match=r"x0 must put every wheelset on the track"):
        run(TRACK, VEHICLE, SETTLED, x0=10.0)


@pytest.mark.slow
def test_converged_in_time_step_and_modes():
    """Halving dt and raising every mode count change the peaks by < 1 %."""
    def peaks(**kw):
        r = run(TRACK, VEHICLE, SETTLED, duration=1.0, **kw)
        return np.array([float(jnp.max(r.wheel_force)), float(jnp.max(jnp.abs(r.carbody_acc)))])

    base = peaks()
    finer = peaks(dt=5e-5)
    more = peaks(modes=jt.ModeCounts(rail=360, slab=12, base=240))
    np.testing.assert_allclose(finer, base, rtol=0.01)
    np.testing.assert_allclose(more, base, rtol=0.01)
