import json

import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.cli import main
from jaxtrack.summary import STATIC_KEYS


def test_static_command_writes_its_files(tmp_path, capsys):
    out = tmp_path / "static"
    assert main(["static", "--amplitude-mm", "12", "--wavelength-m", "15", "--centre-m", "72.5",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "static.json").read_text())
    assert tuple(summary) == STATIC_KEYS
    assert all(isinstance(v, (int, float)) for v in summary.values())
    # the file reports the same solve, converted to mm
    track = jt.Track().centred_on(72.5)
    s = jt.CosineSettlement(0.012, 15.0, 72.5)
    r = jt.solve_static(track, s)
    assert summary["max_gap_mm"] == pytest.approx(1e3 * float(np.max(r.gap)), rel=1e-9)
    assert summary["max_subgrade_force_kN"] == pytest.approx(1e-3 * float(np.max(r.subgrade_force)), rel=1e-9)
    data = np.load(out / "static.npz")
    for key in ("x_rail_m", "z_rail_mm", "z_base_mm", "settlement_mm", "gap_mm",
                "fastener_force_kN", "subgrade_force_kN"):
        assert key in data
    assert (out / "fig10_static_deflections.png").stat().st_size > 10_000
    assert (out / "fig11_static_forces.png").stat().st_size > 10_000
    assert "max_gap_mm" in capsys.readouterr().out


def test_smooth_contact_option(tmp_path):
    assert main(["static", "--contact", "smooth", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "static.json").read_text())["max_gap_mm"] == pytest.approx(5.4, rel=0.02)
