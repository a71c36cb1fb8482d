"""The track-family interface: the static and dynamic stages ask a track for nothing else."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack import _crts1
from jaxtrack._pytree import pytree_dataclass, static
from jaxtrack.track import AbstractTrack

SETTLED = jt.CosineSettlement(0.010, 10.0, 70.0)
MODES = jt.ModeCounts(rail=120, slab=6, base=60)


@pytree_dataclass
class Wrapped(AbstractTrack):
    """A family that only forwards the interface: a stage reaching past it fails here."""

    inner: jt.Track

    x_start = property(lambda self: self.inner.x_start)
    x_end = property(lambda self: self.inner.x_end)
    geometry = property(lambda self: self.inner.geometry)
    g = property(lambda self: self.inner.g)

    def contact_offsets(self, settlement, line):
        return self.inner.contact_offsets(settlement, line)

    def static_operators(self, load_x, load_p):
        return self.inner.static_operators(load_x, load_p)

    def static_fields(self, contact, ops, z_b, z0, line, load_x, load_p):
        return self.inner.static_fields(contact, ops, z_b, z0, line, load_x, load_p)

    def rail_deflection_at(self, result, x):
        return _crts1.rail_deflection_at(self.inner, result, x)

    def base_deflection_at(self, result, x):
        return _crts1.base_deflection_at(self.inner, result, x)

    def modal(self, modes):
        return self.inner.modal(modes)

    def default_modes(self):
        return self.inner.default_modes()

    def resolution(self, name):
        return self.inner.resolution(name)

    layer_names = property(lambda self: self.inner.layer_names)
    spring_names = property(lambda self: self.inner.spring_names)
    static_unknowns = property(lambda self: self.inner.static_unknowns)

    def modal_size(self, modes):
        return self.inner.modal_size(modes)

    period = property(lambda self: self.inner.period)
    n_periods = property(lambda self: self.inner.n_periods)

    def hand_over_maps(self, modes, shifts):
        return self.inner.hand_over_maps(modes, shifts)

    def with_periods(self, n):
        return Wrapped(self.inner.with_periods(n))

    def with_joint_at(self, x):
        return Wrapped(self.inner.with_joint_at(x))


def test_an_incomplete_family_cannot_be_built():
    class NoModal(AbstractTrack):
        x_end = 1.0
        geometry = None

        def static_operators(self, load_x, load_p): ...
        def static_fields(self, *args): ...
        def rail_deflection_at(self, result, x): ...
        def base_deflection_at(self, result, x): ...
        def default_modes(self): ...

    with pytest.raises(TypeError, match="modal"):
        NoModal()
    assert isinstance(jt.Track(), AbstractTrack)


def test_static_stage_uses_only_the_interface():
    track = jt.Track()
    a = jt.solve_static(track, SETTLED)
    b = jt.solve_static(Wrapped(track), SETTLED)
    for name in ("z_rail", "z_base", "subgrade_force", "end_reactions"):
        np.testing.assert_array_equal(np.asarray(getattr(b, name)), np.asarray(getattr(a, name)))
    assert b.layers.keys() == a.layers.keys() == {"x_slab", "z_slab", "mortar_force"}
    for name in a.layers:
        np.testing.assert_array_equal(np.asarray(b.layers[name]), np.asarray(a.layers[name]))
    x = jnp.linspace(20.0, 120.0, 9)
    np.testing.assert_array_equal(np.asarray(jt.rail_deflection_at(b, x)),
                                  np.asarray(jt.rail_deflection_at(a, x)))
    np.testing.assert_array_equal(np.asarray(jt.base_deflection_at(b, x)),
                                  np.asarray(jt.base_deflection_at(a, x)))


@pytest.mark.slow
def test_dynamic_stage_uses_only_the_interface():
    track = jt.Track()
    kw = dict(modes=MODES, duration=0.05)
    a = jt.simulate(jt.Scenario(track, jt.Vehicle(), SETTLED, x0=60.0), **kw)
    b = jt.simulate(jt.Scenario(Wrapped(track), jt.Vehicle(), SETTLED, x0=60.0), **kw)
    np.testing.assert_allclose(np.asarray(b.wheel_force), np.asarray(a.wheel_force), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(b.carbody_acc), np.asarray(a.carbody_acc), rtol=1e-12,
                               atol=1e-15)


def test_modal_layout_is_built_once_per_layout_and_reused():
    _crts1._layout.cache_clear()
    soft = jt.Track(fastener_stiffness=2.0e7, rail_mass=55.0)
    stiff = jt.Track(fastener_stiffness=4.0e7)
    m1, m2 = soft.modal(MODES), stiff.modal(MODES)
    info = _crts1._layout.cache_info()
    assert (info.misses, info.hits) == (1, 1)
    assert m1._lay is m2._lay  # the same read-only arrays
    # the physical values still enter: the rail modes are mass-normalised per track
    ratio = np.asarray(m1.rail_modes) / np.asarray(m2.rail_modes)
    np.testing.assert_allclose(ratio[np.isfinite(ratio)], np.sqrt(60.64 / 55.0), rtol=1e-12)
    jt.Track(n_slabs=31).modal(MODES)  # another layout is another entry
    assert _crts1._layout.cache_info().misses == 2


@pytest.mark.parametrize("x", [41.3, 70.0, 3.0, 2.5])
def test_slabs_are_laid_from_a_given_joint(x):
    base = jt.Track()
    track = base.with_joint_at(x)
    k = (x - track.x_start) / track.slab_period
    assert abs(k - round(k)) < 1e-9  # a slab boundary (the joint's middle) at x
    assert abs(track.x_start - base.x_start) <= 0.5 * base.slab_period + 1e-12
    geo = track.geometry
    # no fastener in the joint: the nearest is past the slab ends' overhang
    assert np.min(np.abs(geo.x_rail - x)) > 0.5 * (track.slab_period - track.slab_length)
    centre = track.centred_on(x)
    assert np.min(np.abs(centre.geometry.slab_centre - x)) < 1e-9


def test_the_periodic_layout_goes_through_the_interface():
    """The paper's layout for a train laid on a forwarding family: moved and lengthened by
    whole periods through ``period``, ``n_periods``, ``with_periods`` and ``centred_on``,
    the same track as on CRTS I itself."""
    from jaxtrack.scenario import layout_for

    train = jt.Train.of(2)
    plain, x0, centre = layout_for(train, 12.0)
    wrapped, x0_w, centre_w = layout_for(train, 12.0, base=Wrapped(jt.Track()))
    assert isinstance(wrapped, Wrapped) and (x0_w, centre_w) == (x0, centre)
    assert wrapped.inner == plain and plain.n_periods > jt.Track().n_periods


def test_experiment_and_sweep_take_the_family_s_own_default_modes():
    """Without ``modes``, ``Experiment.from_record`` and ``sweep`` ask the family for its
    default mode counts (a family's counts class may not be CRTS I's): a family whose
    ``default_modes`` says so is asked."""

    class Asked(Exception):
        pass

    @pytree_dataclass
    class OwnModes(Wrapped):
        def default_modes(self):
            raise Asked

    family = OwnModes(jt.Track())
    t = np.arange(200) / 500.0
    record = jt.Record(time=t, acc=0.01 * np.sin(40.0 * t), position=30.0 + 83.3 * t)
    with pytest.raises(Asked):
        jt.Experiment.from_record(record, track=family)
    with pytest.raises(Asked):
        jt.sweep([0.005], [10.0], track=family, progress=None)


@pytree_dataclass
class SteppedSubgrade(jt.Track):
    """CRTS I over a subgrade whose modulus steps up at ``step_x`` (a cut-fill boundary):
    its tensionless springs each with their own stiffness, a vector where CRTS I has one."""

    stiff_modulus: float = 5.7e8
    """Pa/m, the subgrade's modulus from ``step_x`` on (3x Table 2's)."""
    step_x: float = static(77.5)

    @property
    def subgrade_stiffness(self):
        x = jnp.asarray(self.geometry.x_base)
        modulus = jnp.where(x < self.step_x, self.subgrade_modulus, self.stiff_modulus)
        return modulus * self.base_half_width * self.grid_spacing


def test_tensionless_springs_each_with_their_own_stiffness():
    """The contact iteration of both stages takes the family's springs as it declares them:
    on a subgrade three times stiffer past 77.5 m, level, the base sinks under the track's
    weight by weight / (modulus x width) on each side (a uniformly loaded beam on an elastic
    foundation, averaged over whole slab periods, away from the step and the ends), the
    support forces balance the weight, and the modal track at rest carries the flexibility
    solution's subgrade forces. With the step at the far end the stages give CRTS I's
    results, to round-off."""
    from jaxtrack.dynamics import DEFAULT_DT, Model

    track = SteppedSubgrade()
    r = jt.solve_static(track)
    x, z = np.asarray(r.x_base), np.asarray(r.z_base)
    per = int(round(track.slab_period / track.grid_spacing))
    w = float(track.weight_per_length)
    for lo, modulus in ((22.5, track.subgrade_modulus), (92.5, track.stiff_modulus)):
        first = int(np.searchsorted(x, lo))
        block = z[first:first + 8 * per]
        assert block.mean() == pytest.approx(w / (modulus * track.base_half_width), rel=1e-6)
    support = float(np.sum(r.subgrade_force) + np.sum(r.end_reactions))
    assert support == pytest.approx(w * track.length, rel=1e-11)
    assert np.all(np.asarray(r.compression) > 0)  # level: in contact everywhere

    @jax.jit
    def at_rest(scenario):
        model = Model(scenario, MODES, DEFAULT_DT)
        q, code = model.track_at_rest()
        return model.tm.forces(q, jnp.zeros_like(q), model.z0, scenario.contact).subgrade, code

    f3, code = at_rest(jt.Scenario(track, jt.Vehicle(), None, x0=60.0))
    assert int(code) == 0
    f3 = np.asarray(f3)
    ref = np.asarray(r.subgrade_force)
    for lo in (22.5, 92.5):  # per slab period: the modes' ripple at the step averages out
        first = int(np.searchsorted(x, lo))
        np.testing.assert_allclose(f3[first:first + 8 * per].reshape(8, per).mean(1),
                                   ref[first:first + 8 * per].reshape(8, per).mean(1), rtol=0.005)

    # to the flexibility system's round-off (1e-16 in a product, 1e-8 in the result: its
    # condition number is ~1e8)
    same = jt.solve_static(SteppedSubgrade(step_x=1e3), SETTLED)
    crts1 = jt.solve_static(jt.Track(), SETTLED)
    for name in ("z_rail", "z_base", "subgrade_force", "compression"):
        ref = np.asarray(getattr(crts1, name))
        np.testing.assert_allclose(np.asarray(getattr(same, name)), ref, rtol=0,
                                   atol=1e-7 * float(np.max(np.abs(ref))), err_msg=name)
