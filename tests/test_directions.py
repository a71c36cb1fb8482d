"""Passes towards decreasing chainage: mirrored into the model's coordinate, where every
train runs forwards (Experiment.mirror), and fitted with passes the other way."""

import dataclasses

import jax
import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.inference.experiment import Experiment, predict
from jaxtrack.inference.passes import pass_rows, wavenumbers
from jaxtrack.irregularity import Irregularity, chinese_hsr_psd
from jaxtrack.record import Record
from jaxtrack.resolution import model_resolution

TRACK = jt.Track(n_slabs=40)  # 200 m from 2.5 m
COARSE = model_resolution(TRACK, "coarse")[0]
RATE, SPEED = 200.0, 300 / 3.6
T = np.arange(int(1.6 * RATE)) / RATE


def _backwards(acc=None):
    """A pass from chainage 160 m back towards 27 m at 300 km/h."""
    acc = np.zeros(T.size) if acc is None else acc
    rec = Record(time=T, acc=acc, position=160.0 - SPEED * T)
    return Experiment.from_record(rec, track=TRACK, modes=COARSE, contact=jt.SmoothContact())


def test_a_pass_the_other_way_meets_the_rail_and_the_settlement_mirrored():
    """A record whose positions fall runs in its mirror about its first plus last position,
    covering in chainage what its wheelsets cross. The full model over a drawn rail read
    backwards is the noise model's linear response of that pass in chainage (its rows,
    conj(G) e^{2 pi i kappa X}) once the start from rest has died out; the rows of a pass
    the same way (G, not conjugated) are not. A settlement in chainage is what the pass
    meets: the same model run with the settlement mirrored by hand."""
    e = _backwards()
    end = 160.0 - SPEED * T[-1]
    assert e.mirror == pytest.approx(160.0 + end)
    rear = e.vehicle.wheelset_span
    assert e.coverage == pytest.approx((end + rear, 160.0), abs=1e-9)
    with pytest.raises(ValueError, match="mirror: .* positions rise"):
        Experiment.from_record(Record(time=T, acc=np.zeros(T.size), position=30.0 + SPEED * T),
                               track=TRACK, modes=COARSE, mirror=100.0)

    kappa, dk = wavenumbers()
    a, b = np.random.default_rng(1).standard_normal((2, kappa.size))
    dx = 0.1
    x = dx * np.arange(int(210.0 / dx) + 1)  # chainage 0-210 m
    amp = np.sqrt(1e-6 * chinese_hsr_psd(kappa) * dk)
    theta = 2 * np.pi * kappa[:, None] * x[None, :]
    rail = (amp * a) @ np.cos(theta) + (amp * b) @ np.sin(theta)
    backwards = Irregularity(rail[::-1], x0=float(e.mirror - x[-1]), dx=dx)
    d = dataclasses.replace(e.as_pass(), irregularity=backwards)
    settled = jt.SettlementSum((jt.CosineSettlement(0.006, 12.0, 100.0),
                                jt.CosineSettlement(0.002, 8.0, 118.0)))
    flat = jt.SettlementSum((jt.CosineSettlement(0.0, 12.0, 100.0),
                             jt.CosineSettlement(0.0, 8.0, 118.0)))
    y = np.asarray(predict(d, flat))
    F = pass_rows(e, kappa, dk)
    late = T > 0.8
    assert np.corrcoef(y[late], (F.real @ a + F.imag @ b)[late])[0, 1] > 0.99
    same_way = np.conj(F)
    assert np.corrcoef(y[late], (same_way.real @ a + same_way.imag @ b)[late])[0, 1] < 0.5

    by_hand = jt.SettlementSum(tuple(jt.CosineSettlement(c.amplitude, c.wavelength,
                                                         e.mirror - c.centre)
                                     for c in settled.parts))
    forward = dataclasses.replace(d, mirrored=False)
    np.testing.assert_allclose(np.asarray(predict(d, settled)),
                               np.asarray(predict(forward, by_hand)), rtol=0, atol=1e-12)


def test_the_cli_mirrors_the_slab_joints_of_a_pass_the_other_way():
    """The CLI's track for a pass towards decreasing chainage has its joints where the line
    has them: mirrored about the pass's mirror point, the surveyed joint among them. The
    scan of several passes refuses one the other way, saying what does it."""
    from jaxtrack.cli.record_commands import _track_for

    back = Record(time=T, acc=np.zeros(T.size), position=160.0 - SPEED * T)
    ahead = Record(time=T, acc=np.zeros(T.size), position=30.0 + SPEED * T)
    assert _track_for(ahead, TRACK, None) is TRACK
    about = float(back.position[0] + back.position[-1])
    for joint in (None, 13.1):
        line = TRACK.x_start if joint is None else joint
        mirrored = _track_for(back, TRACK, joint)
        phase = ((about - mirrored.x_start) - line) / TRACK.period
        assert abs(phase - round(phase)) < 1e-9, phase
    # the scan of several passes takes them one way: it says what to do instead
    with pytest.raises(ValueError, match=r"record run\(s\) towards decreasing chainage.*"
                                         r"fit settlements over passes in both directions"):
        jt.scan_passes([ahead, back], progress=None)


@pytest.mark.slow
def test_passes_in_both_directions_over_one_rail_fit_one_settlement():
    """Two twin records over one rail and one 10 mm / 12 m settlement, at 300 km/h one way
    and 330 km/h back (simulated in the mirrored coordinate by hand: the rail read
    backwards, the settlement mirrored, positions mirrored back into chainage), fitted
    together under the default noise model: the estimate in chainage within 4 stds of the
    truth, and fit.json's summary naming the direction and the chainage where each pass
    began. (Measured with this draw: centre std 0.019 m together, 0.060 m from the first
    pass alone.)"""
    from jaxtrack.summary import fit_summary

    long = jt.Track(n_slabs=24, x_start=-47.5)
    modes, dt = model_resolution(long, "coarse")
    truth = np.array([0.010, 12.0, 40.0])
    about = 80.0  # the mirror maps the settlement and the track onto themselves
    irr = jt.sample_irregularity(jax.random.PRNGKey(11), -60.0, 130.0)
    n = np.shape(irr.values)[0]
    back_irr = Irregularity(irr.values[::-1], x0=about - (irr.x0 + irr.dx * (n - 1)),
                            dx=irr.dx)
    records = []
    for k, (kmh, rail, centre) in enumerate(((300, irr, truth[2]),
                                             (330, back_irr, about - truth[2]))):
        records.append(jt.synthesize(
            jt.CosineSettlement(truth[0], truth[1], centre), speed=kmh / 3.6, x0=25.0,
            track=long, modes=modes, dt=dt, irregularity=rail, lead_in=50.0, noise=0.05,
            key=jax.random.PRNGKey(5 + k)))
    records[1] = dataclasses.replace(records[1], position=about - records[1].position)
    passes = [Experiment.from_record(records[0], track=long, modes=modes, dt=dt),
              Experiment.from_record(records[1], track=long, modes=modes, dt=dt, mirror=about)]
    assert passes[1].mirror == about and passes[1].x0 == pytest.approx(25.0)
    profile = jt.CosineProfile((28.0, 52.0))  # what both cover
    res = jt.fit(passes, profile, start=[0.008, 14.0, 41.0], progress=None)
    assert np.all(np.abs(res.params - truth) <= 4 * res.std), (res.params, res.std)
    summary = fit_summary(res, passes, resolution="coarse")
    assert [p["direction"] for p in summary["passes"]] == ["increasing chainage",
                                                            "decreasing chainage"]
    assert summary["passes"][1]["x0_m"] == pytest.approx(about - 25.0)


@pytest.mark.slow
def test_a_scan_the_other_way_finds_what_the_scan_this_way_does_at_the_mirrored_chainage(
        tmp_path):
    """300 m of simulated line with one settlement, scanned as recorded and with its
    positions mirrored into 1000 m - x (the same pass, as the line's other direction would
    number it; 1000 m keeps the slab joints where they were): the mirrored scan runs the
    same windows in its mirror and reports every detection and the statistic at
    1000 m - x, in rising chainage."""
    from jaxtrack.cli import main
    from jaxtrack.inference.scan.model import SCAN_SLABS
    from jaxtrack.record import read_record

    path = tmp_path / "line.csv"
    assert main(["synth", "--line-m", "300", "--amplitude-mm", "8", "--wavelength-m", "12",
                 "--centre-m", "200", "--x0-m", "80", "--noise", "0.05", "--irregularity",
                 "chinese-hsr", "--resolution", "coarse", "--out", str(path)]) == 0
    rec = read_record(path)
    track = jt.Track(n_slabs=SCAN_SLABS)
    modes, dt = model_resolution(track, "coarse")
    kw = dict(track=track, modes=modes, dt=dt, calibration_km=20, fit_detections=False,
              progress=None)
    ahead = jt.scan(rec, **kw)
    back = jt.scan(dataclasses.replace(rec, position=1000.0 - rec.position), **kw)
    assert back.info["direction"] == "decreasing chainage"
    assert len(ahead.detections) >= 1 and abs(ahead.detections[0]["centre_m"] - 200.0) < 2.0
    assert [d["centre_m"] for d in back.detections] == pytest.approx(
        [1000.0 - d["centre_m"] for d in ahead.detections[::-1]], abs=1e-6)
    assert [d["statistic"] for d in back.detections] == pytest.approx(
        [d["statistic"] for d in ahead.detections[::-1]], rel=1e-6)
    np.testing.assert_allclose(back.position, 1000.0 - ahead.position[::-1], atol=1e-6)
    np.testing.assert_allclose(back.statistic, ahead.statistic[::-1], rtol=1e-6, atol=1e-6)
