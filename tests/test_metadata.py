"""A record's metadata sidecar: what it states, what it refuses, and how it meets the
command line (no compiled programs: every check runs before a model is built)."""

import argparse
import dataclasses
import json

import numpy as np
import pytest

from jaxtrack.acquisition import Filter
from jaxtrack.cli import main
from jaxtrack.cli.record_inputs import with_metadata
from jaxtrack.metadata import read_metadata, sidecar_of
from jaxtrack.record import Record, read_record

GOOD = {"units": "g", "sample_rate_hz": 500, "filters": [
    {"kind": "highpass", "cutoff_hz": 0.5},
    {"kind": "lowpass", "cutoff_hz": 100, "order": 4, "phase": "causal"}],
    "sensor": {"offset_m": 8.75, "car": 0}, "position_error_m": 0.4, "vehicle": "crh3",
    "line": "test line", "direction": "down", "date": "2026-11-03"}


def _write(tmp_path, meta, name="rec"):
    csv = tmp_path / f"{name}.csv"
    t = np.arange(200) / 500.0
    with csv.open("w") as fh:
        fh.write("time_s,carbody_acc,position_m\n")
        for ti in t:
            fh.write(f"{float(ti)!r},{1.0 + 0.001 * np.sin(30 * ti):.9f},{100.0 + 80.0 * ti:.6f}\n")
    sidecar = sidecar_of(csv)
    sidecar.write_text(json.dumps(meta))
    return csv, sidecar


def test_a_sidecar_states_the_record_s_units_filters_sensor_and_run(tmp_path):
    csv, sidecar = _write(tmp_path, GOOD)
    assert sidecar.name == "rec.meta.json"
    meta = read_metadata(sidecar)
    assert meta.units == "g" and meta.sample_rate_hz == 500.0
    assert meta.filters == (Filter("highpass", 0.5), Filter("lowpass", 100.0, 4, "causal"))
    assert (meta.sensor_offset_m, meta.sensor_car, meta.position_error_m) == (8.75, 0, 0.4)
    assert meta.describe()["filters"][1] == "lowpass 100 Hz, Butterworth order 4, causal"
    assert meta.describe()["date"] == "2026-11-03"
    record = read_record(csv, units=meta.units)
    np.testing.assert_allclose(record.acc.mean(), 9.80665, rtol=1e-3)
    meta.check_record(record)
    # the command line's options, filled in from it
    args = argparse.Namespace(units=None, position_error_m=None, sensor_offset_m=0.0,
                              vehicle="crh3", filter=None, metadata=None, given=frozenset())
    merged, _ = with_metadata(args, csv)
    assert (merged.units, merged.position_error_m, merged.sensor_offset_m) == ("g", 0.4, 8.75)
    assert merged.acquisition == meta.filters and merged.sensor_car == 0


@pytest.mark.parametrize("change, match", [
    ({"unit": "g"}, "unknown field.*unit in the metadata; the fields are units"),
    ({"units": "mg"}, "units must be one of m/s2, g; got 'mg'"),
    ({"sample_rate_hz": -5}, r"sample_rate_hz must be a number in \(0, inf\)"),
    ({"filters": [{"kind": "lowpass"}]}, r"filters\[0\] must be an object with kind and cutoff_hz"),
    ({"filters": [{"kind": "notch", "cutoff_hz": 50}]}, r"filters\[0\]: filter kind must be one of"),
    ({"filters": [{"kind": "lowpass", "cutoff_hz": 100, "order": 2.5}]},
     r"filters\[0\].order must be a whole number"),
    ({"filters": [{"kind": "lowpass", "cutoff_hz": 100, "slope": 2}]},
     r"unknown field\(s\) slope in filters\[0\]"),
    ({"sensor": {"offset": 1.0}}, r"unknown field\(s\) offset in sensor"),
    ({"sensor": {"offset_m": "front"}}, "sensor.offset_m must be a finite number"),
    ({"sensor": {"car": -1}}, r"sensor.car must be a whole number in \[0, inf\)"),
    ({"position_error_m": 0}, r"position_error_m must be a number in \(0, inf\)"),
    ({"vehicle": "tgv"}, "vehicle must be one of"),
    ({"date": "3 Nov 2026"}, "date must be ISO 8601"),
    ({"line": ""}, "line must be a non-empty string"),
])
def test_bad_metadata_is_refused_naming_the_field(tmp_path, change, match):
    _, sidecar = _write(tmp_path, {**{k: v for k, v in GOOD.items() if k not in change}, **change})
    with pytest.raises(ValueError, match=match):
        read_metadata(sidecar)


def test_a_stated_rate_the_record_contradicts_is_refused(tmp_path):
    _, sidecar = _write(tmp_path, {**GOOD, "sample_rate_hz": 1000})
    record = Record(time=np.arange(200) / 500.0, acc=np.zeros(200))
    with pytest.raises(ValueError, match="sample_rate_hz = 1000 Hz, but record's time steps give 500"):
        read_metadata(sidecar).check_record(record)
    bad = tmp_path / "bad.meta.json"
    bad.write_text("{units: g}")
    with pytest.raises(ValueError, match="bad.meta.json is not valid JSON"):
        read_metadata(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(ValueError, match="must hold one JSON object"):
        read_metadata(bad)


def test_the_command_line_and_the_sidecar_must_agree(tmp_path, capsys):
    csv, _ = _write(tmp_path, GOOD)
    out = str(tmp_path / "o")
    for extra, match in ((["--units", "m/s2"], "--units m/s2 disagrees with rec.meta.json's units = g"),
                         (["--sensor-offset-m", "0"], "--sensor-offset-m 0.0 disagrees with "
                                                      "rec.meta.json's sensor.offset_m = 8.75"),
                         (["--filter", "lowpass:100:4"], "--filter lowpass:100:4 disagrees with "
                                                         "rec.meta.json's filters"),
                         (["--position-error-m", "0.2"], "--position-error-m 0.2 disagrees")):
        assert main(["fit", str(csv), *extra, "--out", out]) == 2
        assert match in capsys.readouterr().err
    for cmd in ("fit", "scan"):
        assert main([cmd, str(csv), "--metadata", str(tmp_path / "none.json"), "--out", out]) == 2
        err = capsys.readouterr().err
        assert "metadata file" in err and "none.json' does not exist" in err
    _write(tmp_path, {**GOOD, "sample_rate_hz": 250})
    assert main(["scan", str(csv), "--out", out]) == 2
    assert "sample_rate_hz = 250 Hz" in capsys.readouterr().err
    assert main(["fit", str(csv), str(csv), "--metadata", str(tmp_path / "rec.meta.json"),
                 "--out", out]) == 2
    assert "--metadata describes one record" in capsys.readouterr().err


def test_a_header_block_states_what_a_sidecar_would(tmp_path, capsys):
    """The same fields as '#' lines above the CSV's header: read as the sidecar is, the
    record read past them with its rows still numbered as in the file; a header block
    beside a sidecar, a line without 'name:', a field twice and a bad value are refused."""
    from jaxtrack.metadata import read_header_block

    plain, sidecar = _write(tmp_path, GOOD)
    sidecar.unlink()
    body = plain.read_text().splitlines(keepends=True)
    lines = [f"# {k}: {json.dumps(v) if not isinstance(v, str) else v}\n" for k, v in GOOD.items()]
    csv = tmp_path / "block.csv"
    csv.write_text("".join(lines + body))
    meta = read_header_block(csv)
    expected = read_metadata(sidecar_of(_write(tmp_path, GOOD, name="twin")[0]))
    assert _same_fields(meta, expected)
    rec = read_record(csv, units="g")
    np.testing.assert_array_equal(rec.acc, read_record(plain, units="g").acc)
    assert read_header_block(plain) is None
    bad = body.copy()
    bad[5] = bad[5].replace(",", ",x", 1)  # the sample at file row len(lines) + 6
    csv.write_text("".join(lines + bad))
    with pytest.raises(ValueError, match=rf"row {len(lines) + 6}, column carbody_acc"):
        read_record(csv, units="g")
    csv.write_text("".join(lines + body))
    args = argparse.Namespace(metadata=None, given=frozenset(), units=None,
                              position_error_m=None, sensor_offset_m=0.0, vehicle="crh3")
    stated, meta = with_metadata(args, csv)
    assert (stated.units, stated.vehicle, meta.line) == ("g", "crh3", "test line")
    sidecar_of(csv).write_text(json.dumps({"units": "g"}))
    with pytest.raises(ValueError, match=r"header block\) and in block.meta.json"):
        with_metadata(args, csv)
    sidecar_of(csv).unlink()
    for block, match in (("# units g\n", "row 1 must read '# name: value'"),
                         ("# units: g\n# units: g\n", "row 2 gives units a second time"),
                         ("# units: furlongs\n", "units must be one of"),
                         ("# colour: red\n", "unknown field.s. colour")):
        csv.write_text(block + "".join(body))
        with pytest.raises(ValueError, match=match):
            read_header_block(csv)


def _same_fields(a, b):
    """Every stated field equal (``source`` names where each came from)."""
    return all(getattr(a, f.name) == getattr(b, f.name) for f in dataclasses.fields(a)
               if f.name != "source")
