"""The joint detection statistic of repeated passes (inference.scan.joint): its likelihood
ratio and the passes drawn over one rail that calibrate it."""

import math
from types import SimpleNamespace

import jax
import numpy as np

import jaxtrack as jt
from jaxtrack.inference.noise import irregularity_response_psd, transfer_function
from jaxtrack.inference.scan import joint
from jaxtrack.inference.scan.model import CENTRE, LEAD, SCAN_SLABS


def test_the_joint_likelihood_ratio_is_chi_square_under_the_null_and_finds_the_amplitude():
    """Three passes' normalised matched filters, correlated as passes over one rail (C), a
    fourth place covered by two of them only: without a settlement the one-sided joint LR
    exceeds chi^2_1's 95 % point (3.84) at 2.5 % of the places (its positive half), as an
    exact likelihood ratio must whatever the correlation; with one it estimates the shared
    amplitude without bias, and the passes together find it more often than the best one
    alone at the same false-alarm rate where their correlation is partial."""
    rng = np.random.default_rng(0)
    C = np.array([[1.0, 0.7, 0.5], [0.7, 1.0, 0.6], [0.5, 0.6, 1.0]])
    L = np.linalg.cholesky(C)
    n = 200_000
    mu = np.broadcast_to(np.array([2.0, 3.0, 2.5])[:, None, None], (3, 1, n)).copy()
    mu[2, 0, n // 2:] = 0.0  # the third pass does not reach the second half
    z = np.einsum("pq,qgk->pgk", L, rng.standard_normal((3, 1, n)))
    z[2, 0, n // 2:] = 0.0
    for half in (slice(0, n // 2), slice(n // 2, n)):
        T, which, _ = joint.joint_statistic(z[..., half], mu[..., half], C[None])
        assert abs(np.mean(T > 3.841) - 0.025) < 0.0025, np.mean(T > 3.841)
        assert np.all(which == 0)
    a = 1.5
    T, _, amp = joint.joint_statistic(z + a * mu, mu, C[None])
    assert abs(np.mean(amp[:n // 2]) - a) < 0.01 and abs(np.mean(amp[n // 2:]) - a) < 0.01
    single = np.max((z + a * mu)[:, 0, :n // 2], axis=0)  # the best pass, sqrt LR
    # a threshold of one pass at 2.5 % over three passes (Bonferroni) against the joint one
    assert np.mean(T[:n // 2] > 3.841) > np.mean(single > 2.394)


def test_passes_drawn_over_one_rail_have_each_pass_s_own_noise_spectrum():
    """Passes drawn over one rail at 270 and 330 km/h: each one's response has the variance
    of the single-record noise model's spectrum at its speed (noise.irregularity_response_psd,
    another route through the transfer function); a pass at one speed shifted along the rail
    by a metre is the other, a metre's samples later."""
    from jaxtrack.resolution import model_resolution

    track = jt.Track(n_slabs=SCAN_SLABS)
    modes, _ = model_resolution(track, "coarse")
    model = SimpleNamespace(track=track, vehicle=jt.Vehicle(), contact=jt.SmoothContact(),
                            modes=modes, sensor_offset=0.0, sensor_car=0, acquisition=(),
                            rate=500.0, n=600)
    speeds = (270.0 / 3.6, 330.0 / 3.6, 330.0 / 3.6)
    rail = joint.Rail([model] * 3, speeds)
    shifts = np.array([[0.0] * 40, [0.0] * 40, [1.0] * 40])
    y = rail.draw(jax.random.PRNGKey(3), 40, shifts)
    scenario = jt.Scenario(track, model.vehicle, jt.UniformSettlement(0.0), speed=speeds[0],
                           contact=model.contact, x0=CENTRE - LEAD)
    transfer = transfer_function(scenario, modes=modes)
    for v, yy in zip(speeds[:2], y):
        f, df, S = irregularity_response_psd(scenario.replace(speed=v), transfer=transfer)
        assert abs(yy.var() / np.sum(S * df) - 1.0) < 0.05, (yy.var(), np.sum(S * df))
    moved = np.corrcoef(y[1].ravel(), y[2].ravel())[0, 1]
    assert 0.2 < moved < 0.999, moved
    # a shift of a metre is a sample delay of v / rate per sample: the same rail, later
    lag = int(round(1.0 / (speeds[2] / model.rate)))
    realigned = np.corrcoef(y[1][:, lag:].ravel(), y[2][:, :-lag].ravel())[0, 1]
    assert realigned > 0.99 and math.isfinite(realigned)
