"""Bad input raises an error that names the parameter and the allowed range."""

import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.cli import main


@pytest.mark.parametrize(
    "make, pattern",
    [
        (lambda: jt.Track(fastener_stiffness=-3e7), r"Track\.fastener_stiffness must lie in \(0, inf\)"),
        (lambda: jt.Track(subgrade_modulus=0.0), r"Track\.subgrade_modulus must lie in \(0, inf\)"),
        (lambda: jt.Track(slab_thickness=float("nan")), r"Track\.slab_thickness must be finite"),
        (lambda: jt.Track(subgrade_damping=-1.0), r"Track\.subgrade_damping must lie in \[0, inf\)"),
        (lambda: jt.Track(n_slabs=2), r"Track\.n_slabs must lie in \[3, inf\)"),
        (lambda: jt.Track(slab_length=6.0), r"slab_length"),
        (lambda: jt.Vehicle(car_mass=0.0), r"Vehicle\.car_mass must lie in \(0, inf\)"),
        (lambda: jt.CosineSettlement(0.01, 0.0, 70.0), r"CosineSettlement\.wavelength must lie in \(0, inf\) m"),
        (lambda: jt.CosineSettlement(-0.01, 10.0, 70.0), r"CosineSettlement\.amplitude must lie in \[0, inf\) m"),
        (lambda: jt.CosineSettlement(float("nan"), 10.0, 70.0), r"CosineSettlement\.amplitude must be finite"),
        (lambda: jt.CosineSettlement(0.01, 10.0, float("inf")), r"CosineSettlement\.centre must be finite"),
        (lambda: jt.FreeFormSettlement(np.array([0.0, np.nan]), 60.0, 70.0), r"FreeFormSettlement\.values must be finite"),
        (lambda: jt.FreeFormSettlement(np.array([0.01]), 70.0, 60.0), r"stop > start"),
        (lambda: jt.SmoothContact(0.0), r"SmoothContact\.width must lie in \(0, inf\) m"),
    ],
)
def test_bad_parameters(make, pattern):
    with pytest.raises(ValueError, match=pattern):
        make()


def test_section_off_the_track():
    track = jt.Track()
    with pytest.raises(ValueError, match=r"settlement section \[145, 155\] m must lie on the track, within \[2.5, 152.5\] m"):
        jt.solve_static(track, jt.CosineSettlement(0.01, 10.0, 150.0))


def test_rail_load_off_the_track():
    with pytest.raises(ValueError, match=r"rail_loads_x must lie in \[2.5, 152.5\] m"):
        jt.solve_static(jt.Track(), rail_loads_x=np.array([200.0]), rail_loads=np.array([1e4]))
    with pytest.raises(ValueError, match=r"rail_loads must be finite"):
        jt.solve_static(jt.Track(), rail_loads_x=np.array([20.0]), rail_loads=np.array([np.nan]))


def test_cli_reports_bad_input(tmp_path, capsys):
    assert main(["static", "--wavelength-m", "-5", "--out", str(tmp_path)]) == 2
    assert "CosineSettlement.wavelength must lie in (0, inf) m" in capsys.readouterr().err
