"""A record's metadata: what the recording says about itself, in a JSON sidecar.

``line.csv`` is described by ``line.meta.json`` beside it (or any file given with
``--metadata``)::

    {
      "units": "g",
      "sample_rate_hz": 500,
      "filters": [{"kind": "highpass", "cutoff_hz": 0.5},
                  {"kind": "lowpass", "cutoff_hz": 100, "order": 4, "phase": "causal"}],
      "sensor": {"offset_m": 0.0, "car": 0},
      "position_error_m": 0.4,
      "position_drift_m": 0.3,
      "odometer_scale_error": 0.001,
      "vehicle": "crh3",
      "line": "Beijing-Shanghai", "direction": "down", "date": "2026-11-03"
    }

A record with several accelerometers names their columns and positions instead of
``sensor.offset_m``::

      "channels": [{"column": "acc_centre_g", "offset_m": 0.0},
                   {"column": "acc_front_g", "offset_m": 8.75}],

The same fields may stand instead in a header block at the top of the record CSV, ``#``
lines above its header row (``read_header_block``)::

    # units: g
    # filters: [{"kind": "highpass", "cutoff_hz": 0.5}]
    # line: Beijing-Shanghai
    time_s,carbody_acc,position_m

A Parquet record (``jaxtrack.parquet``) states them in its file metadata instead, as one
JSON object under the key ``jaxtrack.metadata``. A record with both a header block (or
file metadata) and a sidecar is refused (one place states it).

Every field may be left out. ``units``, ``filters``, ``sensor``, ``channels``,
``position_error_m``, ``position_drift_m``, ``odometer_scale_error`` and ``vehicle`` are
what the fit and the scan would otherwise take from the command line (``--units``,
``--filter``, ``--sensor-offset-m``, ``--channel``, ``--position-error-m``,
``--position-drift-m``, ``--odometer-scale-error``, ``--vehicle``):
an option given there that disagrees with the sidecar is refused, naming both.
``sample_rate_hz`` is checked against the record's own time steps; ``line``,
``direction`` and ``date`` (ISO 8601) are carried into ``fit.json`` / ``scan.json``.
An unknown field, a value of the wrong type or out of range is refused, naming it.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import pathlib

import numpy as np

from ._types import PathLike
from .acquisition import Filter
from .record import UNITS, Record

__all__ = ["RecordMetadata", "read_metadata", "read_header_block", "sidecar_of", "FIELDS",
           "RATE_TOLERANCE"]

FIELDS = ("units", "sample_rate_hz", "filters", "sensor", "channels", "position_error_m",
          "position_drift_m", "odometer_scale_error", "vehicle", "line", "direction", "date")
_SENSOR_FIELDS = ("offset_m", "car")
_CHANNEL_FIELDS = ("column", "offset_m")
_FILTER_FIELDS = ("kind", "cutoff_hz", "order", "phase")
# A stated sampling rate and the record's own (from its median time step) may differ by
# this much, relative: an accelerometer's clock is good to well under 0.1 %
RATE_TOLERANCE = 0.01


@dataclasses.dataclass(frozen=True)
class RecordMetadata:
    """What a record's sidecar states (None or empty: not stated)."""

    units: str | None = None
    """The acceleration's unit (``record.UNITS``)."""
    sample_rate_hz: float | None = None
    """Hz, as the recorder was set."""
    filters: tuple = ()
    """The acquisition's filters (``acquisition.Filter``), in the order applied."""
    sensor_offset_m: float | None = None
    """m, forward +: the accelerometer on the car body relative to its centre."""
    sensor_car: int | None = None
    """The car carrying it (0: the leading car)."""
    channels: tuple = ()
    """A several-accelerometer record's ``(column, offset_m)`` per channel."""
    position_error_m: float | None = None
    """m, the positions' standard error."""
    position_drift_m: float | None = None
    """m, the RMS of their slow drift (``Record.position_drift``)."""
    odometer_scale_error: float | None = None
    """The standard deviation of their scale (``Record.position_scale_error``)."""
    vehicle: str | None = None
    """The vehicle preset (``vehicle.VEHICLES``)."""
    line: str | None = None
    """The line's name."""
    direction: str | None = None
    """The direction of travel (as the manager names it: up, down...)."""
    date: str | None = None
    """ISO 8601 date (or date and time) of the run."""
    source: str = "metadata"
    """For error messages: the file name."""

    def check_record(self, record: Record) -> None:
        """Refuse a stated ``sample_rate_hz`` that the record's time steps contradict."""
        if self.sample_rate_hz is None:
            return
        own = 1.0 / float(np.median(np.diff(record.time)))
        if abs(own / self.sample_rate_hz - 1.0) > RATE_TOLERANCE:
            raise ValueError(f"{self.source}: sample_rate_hz = {self.sample_rate_hz:g} Hz, but "
                             f"{record.source}'s time steps give {own:.6g} Hz")

    def describe(self) -> dict:
        """What goes into fit.json / scan.json."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name not in ("filters", "channels", "source")
               and getattr(self, f.name) is not None}
        if self.filters:
            out["filters"] = [flt.describe() for flt in self.filters]
        if self.channels:
            out["channels"] = [{"column": c, "offset_m": o} for c, o in self.channels]
        out["file"] = self.source
        return out


def sidecar_of(record_path: PathLike) -> pathlib.Path:
    """The sidecar a record's metadata is looked for in: ``NAME.meta.json`` beside
    ``NAME.csv``."""
    path = pathlib.Path(record_path)
    return path.with_name(path.stem + ".meta.json")


def _number(source, name, value, lo, *, lo_open=True, whole=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > lo if lo_open else value >= lo) and (not whole or float(value).is_integer())
    if not ok:
        kind = "a whole number" if whole else "a number"
        bound = f"({lo:g}, inf)" if lo_open else f"[{lo:g}, inf)"
        raise ValueError(f"{source}: {name} must be {kind} in {bound}; got {value!r}")
    return int(value) if whole else float(value)


def _text(source, name, value):
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{source}: {name} must be a non-empty string; got {value!r}")
    return value.strip()


def _unknown(source, where, got, allowed):
    extra = sorted(set(got) - set(allowed))
    if extra:
        raise ValueError(f"{source}: unknown field(s) {', '.join(extra)} in {where}; the "
                         f"fields are {', '.join(allowed)}")


def _channels(source, spec):
    if not isinstance(spec, list) or len(spec) < 2:
        raise ValueError(f"{source}: channels must be a list of two or more objects with "
                         f"{', '.join(_CHANNEL_FIELDS)} (one per accelerometer); got {spec!r}")
    out = []
    for k, ch in enumerate(spec):
        where = f"channels[{k}]"
        if not isinstance(ch, dict):
            raise ValueError(f"{source}: {where} must be an object with "
                             f"{', '.join(_CHANNEL_FIELDS)}; got {ch!r}")
        _unknown(source, where, ch, _CHANNEL_FIELDS)
        missing = [f for f in _CHANNEL_FIELDS if f not in ch]
        if missing:
            raise ValueError(f"{source}: {where} needs {' and '.join(missing)} (every channel "
                             "has its column and its position on the car body)")
        offset = ch["offset_m"]
        if not (isinstance(offset, (int, float)) and not isinstance(offset, bool)
                and math.isfinite(offset)):
            raise ValueError(f"{source}: {where}.offset_m must be a finite number (m); got "
                             f"{offset!r}")
        out.append((_text(source, f"{where}.column", ch["column"]), float(offset)))
    names = [c for c, _ in out]
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        raise ValueError(f"{source}: channels name the column(s) {', '.join(dup)} twice")
    return tuple(out)


def read_metadata(path: PathLike) -> RecordMetadata:
    """Read and check a record's JSON sidecar (see the module docstring).

    Args:
        path: the JSON file.

    Returns:
        A ``RecordMetadata``; an unreadable file, an unknown field, a value of the wrong
        type or outside its range raise ``ValueError`` naming the field.
    """
    path = pathlib.Path(path)
    source = path.name
    if not path.is_file():
        raise ValueError(f"metadata file {str(path)!r} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{source} is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{source} must hold one JSON object (fields {', '.join(FIELDS)})")
    return _parse(data, source)


def read_header_block(path: PathLike) -> RecordMetadata | None:
    """The metadata a record CSV states in a header block: ``#`` lines above its header row,
    one field each, ``# name: value`` (the value as JSON, or as text where it is not JSON:
    ``# units: g``, ``# filters: [{"kind": "highpass", "cutoff_hz": 0.5}]``), the fields
    of a sidecar. None when the CSV has no such lines. A Parquet record states them in its
    file metadata instead (``parquet.METADATA_KEY``, a sidecar's JSON object).

    Args:
        path: the record CSV.

    Returns:
        A ``RecordMetadata`` (``source`` names the CSV's header block), or None; a line
        without ``name:``, a field given twice, and everything a sidecar refuses raise
        ``ValueError`` naming the row.
    """
    from . import parquet

    path = pathlib.Path(path)
    if parquet.is_parquet(path):
        data = parquet.file_metadata(path) if path.is_file() else None
        return None if data is None else _parse(
            data, f"{path.name} (file metadata {parquet.METADATA_KEY.decode()})")
    source = f"{path.name} (header block)"
    try:
        with open(path, encoding="utf-8-sig") as fh:
            lines = []
            for line in fh:
                if not line.lstrip().startswith("#"):
                    break
                lines.append(line.strip())
    except (OSError, UnicodeDecodeError):
        return None  # the CSV's own reading names what is wrong with it
    if not lines:
        return None
    data = {}
    for row, line in enumerate(lines, start=1):
        name, sep, value = line.lstrip("#").partition(":")
        name, value = name.strip(), value.strip()
        if not sep or not name:
            raise ValueError(f"{source}: row {row} must read '# name: value' (a field of "
                             f"{', '.join(FIELDS)}); got {line!r}")
        if name in data:
            raise ValueError(f"{source}: row {row} gives {name} a second time")
        try:
            data[name] = json.loads(value)
        except json.JSONDecodeError:
            data[name] = value
    return _parse(data, source)


def _parse(data: dict, source: str) -> RecordMetadata:
    from .vehicle import VEHICLES

    _unknown(source, "the metadata", data, FIELDS)
    out = {"source": source}
    if "units" in data:
        if data["units"] not in UNITS:
            raise ValueError(f"{source}: units must be one of {', '.join(UNITS)}; got "
                             f"{data['units']!r}")
        out["units"] = data["units"]
    if "sample_rate_hz" in data:
        out["sample_rate_hz"] = _number(source, "sample_rate_hz", data["sample_rate_hz"], 0.0)
    if "filters" in data:
        filters = data["filters"]
        if not isinstance(filters, list):
            raise ValueError(f"{source}: filters must be a list of objects with "
                             f"{', '.join(_FILTER_FIELDS)}; got {filters!r}")
        parsed = []
        for i, spec in enumerate(filters):
            where = f"filters[{i}]"
            if not isinstance(spec, dict) or "kind" not in spec or "cutoff_hz" not in spec:
                raise ValueError(f"{source}: {where} must be an object with kind and cutoff_hz "
                                 f"(optionally order, phase); got {spec!r}")
            _unknown(source, where, spec, _FILTER_FIELDS)
            try:
                parsed.append(Filter(spec["kind"],
                                     _number(source, f"{where}.cutoff_hz", spec["cutoff_hz"], 0.0),
                                     **({"order": _number(source, f"{where}.order", spec["order"],
                                                          1.0, lo_open=False, whole=True)}
                                        if "order" in spec else {}),
                                     **({"phase": spec["phase"]} if "phase" in spec else {})))
            except ValueError as err:
                raise ValueError(f"{source}: {where}: {err}") from None
        out["filters"] = tuple(parsed)
    if "sensor" in data:
        sensor = data["sensor"]
        if not isinstance(sensor, dict):
            raise ValueError(f"{source}: sensor must be an object with {', '.join(_SENSOR_FIELDS)}"
                             f"; got {sensor!r}")
        _unknown(source, "sensor", sensor, _SENSOR_FIELDS)
        if "offset_m" in sensor:
            value = sensor["offset_m"]
            if not (isinstance(value, (int, float)) and not isinstance(value, bool)
                    and math.isfinite(value)):
                raise ValueError(f"{source}: sensor.offset_m must be a finite number (m); got "
                                 f"{value!r}")
            out["sensor_offset_m"] = float(value)
        if "car" in sensor:
            out["sensor_car"] = _number(source, "sensor.car", sensor["car"], 0.0, lo_open=False,
                                        whole=True)
    if "channels" in data:
        out["channels"] = _channels(source, data["channels"])
        if "sensor_offset_m" in out:
            raise ValueError(f"{source}: give each channel's offset_m in channels, or one "
                             "sensor.offset_m, not both")
    if "position_error_m" in data:
        out["position_error_m"] = _number(source, "position_error_m", data["position_error_m"],
                                          0.0)
    if "position_drift_m" in data:
        out["position_drift_m"] = _number(source, "position_drift_m", data["position_drift_m"],
                                          0.0, lo_open=False)
    if "odometer_scale_error" in data:
        out["odometer_scale_error"] = _number(source, "odometer_scale_error",
                                              data["odometer_scale_error"], 0.0, lo_open=False)
        if out["odometer_scale_error"] > 0.1:
            raise ValueError(f"{source}: odometer_scale_error must lie in [0, 0.1] (a fraction: "
                             f"0.001 is 0.1 %); got {data['odometer_scale_error']!r}")
    if "vehicle" in data:
        if data["vehicle"] not in VEHICLES:
            raise ValueError(f"{source}: vehicle must be one of {', '.join(VEHICLES)}; got "
                             f"{data['vehicle']!r}")
        out["vehicle"] = data["vehicle"]
    for name in ("line", "direction"):
        if name in data:
            out[name] = _text(source, name, data[name])
    if "date" in data:
        date = _text(source, "date", data["date"])
        try:
            datetime.datetime.fromisoformat(date)
        except ValueError:
            raise ValueError(f"{source}: date must be ISO 8601 (2026-11-03 or "
                             f"2026-11-03T14:05:00); got {date!r}") from None
        out["date"] = date
    return RecordMetadata(**out)
