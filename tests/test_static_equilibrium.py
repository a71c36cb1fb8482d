"""Statics that must hold whatever the parameters: equilibrium, translation, and an
independent stiffness-method solution of the same track."""

import numpy as np
import pytest
from _fe_reference import solve_fe

import jaxtrack as jt


def _total_weight(track):
    geo = track.geometry
    n = geo.slab_centre.size
    g = float(track.g)
    return (float(track.rail_mass) * track.length + float(track.slab_mass) * track.slab_length * n
            + float(track.base_mass) * track.length) * g


@pytest.mark.parametrize("contact", [jt.ExactContact(), jt.SmoothContact(1e-6)])
def test_support_forces_balance_weight(contact):
    track = jt.Track()
    s = jt.CosineSettlement(0.010, 10.0, 70.0)
    loads_x, loads = np.array([40.3125, 70.0, 100.0]), np.array([6.6e4, 8.0e4, 1.0e4])
    r = jt.solve_static(track, s, contact=contact, rail_loads_x=loads_x, rail_loads=loads)
    total = _total_weight(track) + loads.sum()
    support = float(np.sum(r.subgrade_force) + np.sum(r.end_reactions))
    assert support == pytest.approx(total, rel=1e-11)


def test_each_slab_in_equilibrium():
    """Force and moment about its centre: fastener loads + weight = mortar reactions."""
    track = jt.Track()
    r = jt.solve_static(track, jt.CosineSettlement(0.010, 10.0, 70.0))
    geo = track.geometry
    n, n2 = geo.x_slab.shape
    f1_on_slab = np.zeros(n * n2)
    np.add.at(f1_on_slab, geo.fastener_slab_node, np.asarray(r.fastener_force))
    f1_on_slab = f1_on_slab.reshape(n, n2)
    f2 = np.asarray(r.layers["mortar_force"])
    weight = float(track.slab_mass * track.g) * track.slab_length
    arm = geo.x_slab - geo.slab_centre[:, None]
    np.testing.assert_allclose(f1_on_slab.sum(1) + weight, f2.sum(1), rtol=1e-9)
    np.testing.assert_allclose((arm * (f1_on_slab - f2)).sum(1), 0.0, atol=1e-6 * weight)


def test_no_settlement_every_spring_carries_its_share():
    """Away from the simply supported ends each subgrade spring carries the weight per spring.

    The slab joints put a ripple on it (the base is stiff, so small): within 1 %
    spring by spring, and to round-off averaged over a slab period.
    """
    track = jt.Track()
    r = jt.solve_static(track)
    x, f3 = np.asarray(r.x_base), np.asarray(r.subgrade_force)
    share = float(track.weight_per_length) * track.grid_spacing
    interior = (x > track.x_start + 20) & (x < track.x_end - 20)
    np.testing.assert_allclose(f3[interior], share, rtol=0.01)
    per_period = int(round(track.slab_period / track.grid_spacing))
    start = int(np.argmax(interior)) + per_period - int(np.argmax(interior)) % per_period - 1
    block = f3[start:start + 10 * per_period].reshape(10, per_period).mean(1)
    np.testing.assert_allclose(block, share, rtol=1e-8)
    assert np.all(np.asarray(r.contact) == 1)


def test_uniform_settlement_is_rigid_translation():
    """Shifted by exactly the settlement, forces unchanged.

    Tolerance: the dense flexibility system loses ~1e-8 of the displacement
    magnitude to round-off; at 12 mm that is ~0.01 N on a fastener force
    (k1 * 3e-10 m), hence atol 0.05 N on forces and 1e-10 m on displacements.
    """
    track = jt.Track()
    r0 = jt.solve_static(track)
    r1 = jt.solve_static(track, jt.UniformSettlement(0.012))
    for name in ("z_rail", "z_slab", "z_base"):
        np.testing.assert_allclose(np.asarray(_field(r1, name)) - np.asarray(_field(r0, name)),
                                   0.012, atol=1e-10)
    for name in ("fastener_force", "mortar_force", "subgrade_force", "end_reactions"):
        np.testing.assert_allclose(_field(r1, name), _field(r0, name), rtol=1e-7, atol=0.05)


@pytest.mark.parametrize(
    "settlement, loads",
    [
        (jt.CosineSettlement(0.010, 10.0, 70.0), ()),
        (jt.CosineSettlement(0.020, 20.0, 60.0), ((70.3125, 6.6e4), (72.8125, 6.6e4))),
    ],
)
def test_agrees_with_stiffness_method(settlement, loads):
    track = jt.Track()
    fe = solve_fe(track, lambda x: np.asarray(settlement(x)), loads)
    kw = {}
    if loads:
        kw = dict(rail_loads_x=np.array([p[0] for p in loads]), rail_loads=np.array([p[1] for p in loads]))
    r = jt.solve_static(track, settlement, **kw)
    np.testing.assert_array_equal(np.asarray(r.contact), fe["contact"])
    scale = np.abs(fe["z_base"]).max()
    for name in ("z_rail", "z_slab", "z_base"):
        np.testing.assert_allclose(np.asarray(_field(r, name)), fe[name], atol=1e-8 * scale)


@pytest.mark.parametrize("k1, tol", [(3.0e6, 1e-3), (3.0e7, 1e-2)])
def test_point_load_against_hetenyi(k1, tol):
    """Rail on fasteners over a rigid substructure vs Hetenyi's infinite beam on Winkler.

    w(x) = P beta / (2k) exp(-beta|x|) (cos beta|x| + sin beta|x|), k = k1 / spacing.
    The fasteners are discrete, 0.625 m apart; the closed form smears them. The
    gap scales with (beta a)^2: measured 0.02 % at beta a = 0.41 (soft pads) and
    0.25 % at beta a = 0.73 (Table 2 pads), so tolerances of 0.1 % and 1 % of the
    peak. Mortar and subgrade are made 1e4 times stiffer so the slabs stay put.
    """
    track = jt.Track(fastener_stiffness=k1, mortar_E=3e12, subgrade_modulus=1.9e12)
    x0, P = float(track.geometry.x_rail[120]), 1.0e5
    r0 = jt.solve_static(track)
    r1 = jt.solve_static(track, rail_loads_x=np.array([x0]), rail_loads=np.array([P]))
    x = np.linspace(x0 - 6, x0 + 6, 241)
    w = np.asarray(jt.rail_deflection_at(r1, x) - jt.rail_deflection_at(r0, x))
    k = k1 / track.fastener_spacing
    beta = (k / (4 * float(track.rail_EI))) ** 0.25
    d = np.abs(x - x0)
    expected = P * beta / (2 * k) * np.exp(-beta * d) * (np.cos(beta * d) + np.sin(beta * d))
    np.testing.assert_allclose(w, expected, atol=tol * expected.max())


def _field(result, name):
    """A result's field by name, the family's own layers (CRTS I's slab, mortar) included."""
    return result.layers[name] if name in result.layers else getattr(result, name)
