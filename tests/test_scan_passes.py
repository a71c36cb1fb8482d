"""Repeated passes of one line scanned together (inference.scan.repeated): the passes lined
up on the settlements they share, each settlement fitted over every pass."""

import csv
import dataclasses
import json
from types import SimpleNamespace

import jax
import numpy as np
import pytest

import jaxtrack as jt
from jaxtrack.cli import main
from jaxtrack.inference.scan import repeated


def _scanned(*rows):
    """A pass's scan as the lining up reads it: its detections (centre, wavelength, LR)."""
    return SimpleNamespace(detections=[
        {"centre_m": c, "wavelength_m": w, "statistic": s, "amplitude_mm": 5.0,
         "false_alarm_probability": 0.01} for c, w, s in rows])


def test_passes_are_lined_up_on_the_detections_they_share():
    """A pass whose positions read 7.5 m short sees the first pass's settlements 7.5 m early:
    its offset is the one that puts the most of them at one place (not the 20 m that pairs
    one of its detections with a neighbour of the first pass's), the mean of their
    differences; a pass that shares none is taken as located. The detections then group
    by place, one per pass in a group."""
    first = _scanned((100.0, 10.0, 80.0), (160.0, 12.0, 50.0), (400.0, 8.0, 30.0),
                     (320.0, 9.0, 35.0))
    short = _scanned((92.4, 10.0, 60.0), (152.6, 12.0, 45.0), (392.5, 8.0, 25.0),
                     (300.0, 9.0, 40.0))
    alone = _scanned((700.0, 10.0, 40.0))
    offsets, matched = repeated._rough_offsets([first, short, alone])
    assert matched == [0, 3, 0]
    assert offsets[1] == pytest.approx(np.mean([7.6, 7.4, 7.5])) and offsets[2] == 0.0
    groups = repeated._groups([first, short, alone], offsets)
    places = sorted(sorted(p for p, _ in g) for g in groups)
    assert places == [[0], [0, 1], [0, 1], [0, 1], [1], [2]]


def test_repeated_pass_scans_refuse_what_they_cannot_do(tmp_path, capsys):
    rec = jt.Record(time=np.arange(100) / 500.0, acc=np.zeros(100),
                    position=80.0 + 80.0 * np.arange(100) / 500.0)
    with pytest.raises(ValueError, match="two or more records"):
        jt.scan_passes([rec])
    with pytest.raises(ValueError, match=r"each of 5 statistics \(4 passes and their joint "
                                         r"one\) is thresholded at 0.05 / 5 = 0.01 per km, "
                                         r"which needs calibration_km >= 100; got 50"):
        jt.scan_passes([rec] * 4, false_alarm_rate=0.05, calibration_km=50)
    with pytest.raises(ValueError, match=r"0.05 / 4 = 0.0125 per km, which needs "
                                         r"calibration_km >= 80; got 50"):
        jt.scan_passes([rec] * 4, false_alarm_rate=0.05, calibration_km=50, joint=False)
    with pytest.raises(ValueError, match="one cosine per settlement|with one cosine"):
        jt.scan_passes([rec] * 2, profile="free")
    path = tmp_path / "a.csv"
    jt.write_record(path, rec)
    for extra, match in ((["--metadata", str(tmp_path / "a.meta.json")], "--metadata describes"),
                         (["--positions", str(path)], "--positions: a position log is one"),
                         (["--profile", "free"], "--profile free: several passes")):
        assert main(["scan", str(path), str(path), *extra, "--out", str(tmp_path / "o")]) == 2
        assert match in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.optimised
def test_two_passes_over_one_rail_are_lined_up_and_fitted_together(tmp_path):
    """Two passes of 300 m of line at the coarse preset over one random irregularity (300
    and 270 km/h, 5 % noise each, one 8 mm / 12 m settlement), the second's positions
    reading 2.4 m short: ``jaxtrack scan a.csv b.csv`` finds the settlement in both,
    recovers the offset within 0.3 m (and its own 3 standard deviations), and sizes the
    settlement over both passes: centre within 1 m of the first pass's chainage, amplitude
    and wavelength within 15 % or 3 of their standard deviations."""
    from jaxtrack.line import synthesize_line
    from jaxtrack.resolution import model_resolution

    seg_modes, dt = model_resolution(jt.Track(), "coarse")
    rail = jt.sample_irregularity(jax.random.PRNGKey(21), -100.0, 500.0)
    truth = jt.CosineSettlement(0.008, 12.0, 230.0)
    paths = []
    for k, (kmh, off) in enumerate(((300.0, 0.0), (270.0, 2.4))):
        rec = synthesize_line(truth, speed=kmh / 3.6, length=300.0, x0=80.0, noise=0.05,
                              key=jax.random.PRNGKey(30 + k), irregularity=rail,
                              modes=seg_modes, dt=dt)
        paths.append(tmp_path / f"pass{k}.csv")
        jt.write_record(paths[-1], dataclasses.replace(rec, position=rec.position - off))
    out = tmp_path / "scan"
    assert main(["scan", *map(str, paths), "--calibration-km", "100", "--resolution", "coarse",
                 "--out", str(out)]) == 0
    with open(out / "settlements.csv") as fh:
        rows = list(csv.DictReader(fh))
    summary = json.loads((out / "scan.json").read_text())
    near = [r for r in rows if abs(float(r["centre_m"]) - 230.0) < 5.0]
    assert len(near) == 1, rows
    row = near[0]
    assert row["passes_detected"] == "1;2" and row["passes_fitted"] == "1;2"
    # the passes' joint statistic sees it too, and finds nothing that neither pass found
    assert float(row["joint_statistic"]) > summary["joint"]["threshold"]
    assert summary["joint"]["added"] == 0 and all(r["passes_detected"] for r in rows)
    offset, offset_std = summary["offsets_m"][1], summary["offsets_m_std"][1]
    assert abs(offset - 2.4) <= min(0.3, 3.0 * offset_std), (offset, offset_std)
    assert abs(float(row["centre_m"]) - 230.0) < 1.0
    for name, true in (("amplitude_mm", 8.0), ("wavelength_m", 12.0)):
        err = abs(float(row[name]) - true)
        assert err < max(0.15 * true, 3.0 * float(row[name + "_std"])), (name, row)
    assert [p["offset_m"] for p in summary["passes"]] == summary["offsets_m"]
    assert all((out / f"scan_pass{k}.png").is_file() for k in (1, 2))
