"""The free-form scan: its summary columns, and a scan with them, in a file of its own: at
~5 min the scan is the suite's longest test, and the xdist workers take whole files, so here
it can run beside the other scans' file."""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.inference.scan import refinement

sc = importlib.import_module("jaxtrack.inference.scan")


def test_free_form_summary_and_its_standard_deviations():
    """A free-form fit's columns: a 9 mm / 12 m cosine sampled at nodes 1 m apart gives its
    depth, centre and wavelength (twice the width at half depth) within the nodes'
    resolution; the linearised standard deviations match the scatter of the summary over
    4000 draws of the nodal depths from the fit's covariance (within 10 %)."""
    from types import SimpleNamespace

    prof = jt.FreeProfile((40.0, 64.0))
    nodes = np.asarray(prof.nodes)
    depths = np.asarray(jt.CosineSettlement(0.009, 12.0, 52.3)(jnp.asarray(nodes)))
    top, centre, wave = refinement.free_summary(nodes, depths)
    assert abs(top - 0.009) < 0.009 * (1 - np.cos(np.pi / 12.0))  # half a node off the top
    assert abs(centre - 52.3) < 0.05 and abs(wave - 12.0) < 0.3
    rng = np.random.default_rng(3)
    A = rng.normal(size=(nodes.size, nodes.size))
    cov = 1e-8 * (A @ A.T / nodes.size + np.eye(nodes.size))  # ~0.1 mm per node, correlated
    result = SimpleNamespace(params=depths, cov=cov, profile=prof)
    cols = refinement.free_columns(result, shift=100.0)
    assert cols["centre_m"] == pytest.approx(centre + 100.0)
    draws = rng.multivariate_normal(depths, cov, size=4000)
    summaries = np.array([refinement.free_summary(nodes, d) for d in draws])
    for j, name, unit in ((0, "amplitude_mm", 1e3), (1, "centre_m", 1.0), (2, "wavelength_m", 1.0)):
        assert cols[name + "_std"] == pytest.approx(unit * summaries[:, j].std(), rel=0.1), name


@pytest.mark.slow
@pytest.mark.optimised
def test_a_free_form_scan_sizes_a_settlement():
    """``profile="free"`` on 300 m of line at the coarse preset (one 9 mm / 14 m cosine,
    random irregularity, 5 % noise, braking): one detection there, its deepest depth,
    centre and equivalent wavelength (twice the width at half depth) within 15 %, 1 m and
    20 % of the cosine's, or within 3 of their standard deviations."""
    from jaxtrack.line import synthesize_line
    from jaxtrack.resolution import model_resolution

    track = jt.Track(n_slabs=sc.SCAN_SLABS)
    modes, dt = model_resolution(track, "coarse")
    seg_modes, _ = model_resolution(jt.Track(), "coarse")
    k1, k2 = jax.random.split(jax.random.PRNGKey(4))
    rec = synthesize_line(jt.CosineSettlement(0.009, 14.0, 230.0), speed=300 / 3.6,
                          length=300.0, x0=80.0, acceleration=-0.25, noise=0.05, key=k1,
                          irregularity_key=k2, modes=seg_modes, dt=dt)
    res = sc.scan(rec, track=track, modes=modes, dt=dt, profile="free", calibration_km=100,
                  progress=None)
    near = [r for r in res.rows() if abs(r["centre_m"] - 230.0) < 5.0]
    assert len(near) == 1, res.rows()
    row = near[0]
    assert isinstance(res.fits[res.rows().index(row)].result.settlement, jt.FreeFormSettlement)
    for name, true, tol in (("amplitude_mm", 9.0, 0.15 * 9.0), ("centre_m", 230.0, 1.0),
                            ("wavelength_m", 14.0, 0.2 * 14.0)):
        assert abs(row[name] - true) < max(tol, 3.0 * row[name + "_std"]), (name, row)
