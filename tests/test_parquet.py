"""Records as Parquet files: the CSV's columns and checks, the metadata in the file."""

import argparse
import json
import sys

import numpy as np
import pytest

from jaxtrack.cli.record_inputs import with_metadata
from jaxtrack.metadata import read_header_block, read_metadata, sidecar_of
from jaxtrack.record import Record, read_record, write_record

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

META = {"units": "m/s2", "sample_rate_hz": 500, "position_error_m": 0.4,
        "filters": [{"kind": "lowpass", "cutoff_hz": 100, "order": 4, "phase": "causal"}],
        "channels": [{"column": "centre_m_s2", "offset_m": 0.0},
                     {"column": "front_m_s2", "offset_m": 8.75}],
        "line": "test line", "direction": "down", "date": "2026-11-03"}


def _record(n=400, rate=500.0):
    t = np.arange(n) / rate
    acc = np.stack([0.01 * np.sin(30 * t) + 1e-17 * np.arange(n), 0.02 * np.cos(7 * t)])
    return Record(time=t, acc=acc, position=100.0 + 80.0 * t + 0.3 * np.sin(t))


def test_a_parquet_record_is_the_csv_record_and_states_its_metadata(tmp_path):
    """A several-channel record written as Parquet and as CSV, each with its metadata in
    the file: both read back bit for bit, and both state what the same fields in a sidecar
    state (a Parquet file's key-value metadata, a CSV's header block), so a fit's options
    come out of either the same."""
    rec, channels = _record(), ("centre_m_s2", "front_m_s2")
    pq_path, csv_path = tmp_path / "run.parquet", tmp_path / "run.csv"
    for path in (pq_path, csv_path):
        write_record(path, rec, channels=channels, metadata=META)
    twin = tmp_path / "twin.csv"
    write_record(twin, rec, channels=channels)
    sidecar_of(twin).write_text(json.dumps(META))
    want = read_metadata(sidecar_of(twin))
    for path in (pq_path, csv_path):
        back = read_record(path, channels=channels)
        for name in ("time", "acc", "position"):
            np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))
        meta = read_header_block(path)
        assert meta is not None and meta.source.startswith(path.name)
        assert all(getattr(meta, f) == getattr(want, f) for f in
                   ("units", "sample_rate_hz", "position_error_m", "filters", "channels",
                    "line", "direction", "date"))
        args = argparse.Namespace(metadata=None, given=frozenset(), units=None,
                                  position_error_m=None, sensor_offset_m=0.0, vehicle="crh3")
        stated, _ = with_metadata(args, path)
        assert stated.channels_stated == want.channels and stated.position_error_m == 0.4
    # the file is columnar binary: a sample's float64 in fewer bytes than its CSV text
    assert pq_path.stat().st_size < csv_path.stat().st_size
    plain = tmp_path / "plain.parquet"
    write_record(plain, Record(time=rec.time, acc=rec.acc[0]))
    assert read_header_block(plain) is None and read_record(plain).position is None
    sidecar_of(pq_path).write_text(json.dumps({"units": "m/s2"}))
    with pytest.raises(ValueError, match=r"run.parquet states its metadata in run.parquet "
                                         r"\(file metadata jaxtrack.metadata\) and in "
                                         r"run.meta.json"):
        with_metadata(args, pq_path)


def _table(tmp_path, columns, metadata=None, name="bad.parquet"):
    table = pa.table(columns)
    if metadata is not None:
        table = table.replace_schema_metadata({b"jaxtrack.metadata": metadata})
    path = tmp_path / name
    pq.write_table(table, path)
    return path


def test_a_bad_parquet_record_is_refused_naming_its_column_and_row(tmp_path, monkeypatch):
    t = np.arange(50) / 500.0
    acc = 0.01 * np.sin(30 * t)
    cases = (
        ({"carbody_acc_m_s2": acc}, "bad.parquet is missing the column.s. time_s; its "
                                    "header is carbody_acc_m_s2"),
        ({"time_s": t}, "bad.parquet needs one acceleration column"),
        ({"time_s": t, "carbody_acc_m_s2": np.where(np.arange(50) == 7, np.nan, acc)},
         r"row 8, column carbody_acc_m_s2 must be finite; got nan"),
        ({"time_s": t, "carbody_acc_m_s2": pa.array([None if k == 3 else v for k, v in
                                                     enumerate(acc)])},
         r"row 4, column carbody_acc_m_s2 is empty \(null\)"),
        ({"time_s": t, "carbody_acc_m_s2": [f"{v}" for v in acc]},
         "column carbody_acc_m_s2 holds string, not numbers"),
        ({"time_s": t[::-1].copy(), "carbody_acc_m_s2": acc}, r"time_s must be strictly "
                                                              r"increasing; row 2"),
    )
    for columns, match in cases:
        with pytest.raises(ValueError, match=match):
            read_record(_table(tmp_path, columns))
    good = {"time_s": t, "carbody_acc_m_s2": acc}
    for raw, match in ((b"{not json", "is not valid JSON"),
                       (b"[1, 2]", "must hold one JSON object"),
                       (json.dumps({"colour": "red"}).encode(), "unknown field.s. colour")):
        with pytest.raises(ValueError, match=match):
            read_header_block(_table(tmp_path, good, raw))
    (tmp_path / "text.parquet").write_text("time_s,carbody_acc_m_s2\n0,1\n")
    with pytest.raises(ValueError, match="text.parquet is not a readable Parquet file"):
        read_record(tmp_path / "text.parquet")
    with pytest.raises(ValueError, match="record file .*none.parquet' does not exist"):
        read_record(tmp_path / "none.parquet")
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # as if it were not installed
    with pytest.raises(ValueError, match=r"needs pyarrow: pip install 'jaxtrack\[parquet\]'"):
        read_record(_table(tmp_path, good, name="good.parquet"))
