"""Paper Sec. 4.2 (10 mm / 10 m cosine settlement at x = 70 m) against our static solve.

Tolerances: 2 % on every value the paper gives to 3 significant figures. The
arched gaps beside the section are given as 'approximately 0.05 mm' (one
figure); we accept 0.05 +- 0.015 mm and measure 0.043 mm. The far-field forces
are the paper's swapped labels put right (0.37-0.38 kN per fastener is the
rail's weight per fastener; 5.37 kN per subgrade spring the whole track's).
"""

import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.summary import static_summary


@pytest.fixture(scope="module")
def case():
    track = jt.Track().centred_on(70.0)
    settlement = jt.CosineSettlement(0.010, 10.0, 70.0)
    result = jt.solve_static(track, settlement)
    return track, settlement, result, static_summary(result)


def test_converged(case):
    *_, result, _ = case
    assert bool(result.converged) and not bool(result.cycling)


@pytest.mark.parametrize(
    "key, paper",
    [
        ("rail_centre_deflection_mm", 4.59),
        ("slab_centre_deflection_mm", 4.60),
        ("base_centre_deflection_mm", 4.60),
        ("max_gap_mm", 5.4),
        ("centre_unsupported_length_m", 7.5),
        ("far_subgrade_force_kN", 5.37),
        ("max_subgrade_force_kN", 37.29),
        ("max_fastener_force_kN", 1.92),
    ],
)
def test_paper_value(case, key, paper):
    *_, summary = case
    assert summary[key] == pytest.approx(paper, rel=0.02)


def test_far_fastener_force(case):
    *_, summary = case
    assert 0.37 <= summary["far_fastener_force_kN"] <= 0.38


def test_peaks_near_section_boundaries(case):
    """Both force peaks at about +-4.69 m from the centre (within one grid spacing)."""
    *_, result, _ = case
    for x, f in ((result.x_base, result.subgrade_force), (result.x_rail, result.fastener_force)):
        x, f = np.asarray(x), np.asarray(f)
        left, right = x < 70, x > 70
        for side, sign in ((left, -1), (right, 1)):
            peak = x[side][np.argmax(f[side])]
            assert peak - 70 == pytest.approx(sign * 4.69, abs=0.3125)


def test_arched_gaps_beside_the_section(case):
    *_, result, _ = case
    x, gap, contact = np.asarray(result.x_base), np.asarray(result.gap), np.asarray(result.contact)
    for side in (x < 65, x > 75):
        assert np.any(contact[side] == 0), "an unsupported arch on each side"
        assert 0.035e-3 <= gap[side].max() <= 0.065e-3


def test_fasteners_in_tension_where_unsupported(case):
    """Paper: 'the values of the fastener resistances in these areas are negative'."""
    *_, result, _ = case
    x, f1 = np.asarray(result.x_rail), np.asarray(result.fastener_force)
    assert np.all(f1[np.abs(x - 70) < 2.0] < 0)
    assert np.any(f1[(x > 60) & (x < 65)] < 0) and np.any(f1[(x > 75) & (x < 80)] < 0)
