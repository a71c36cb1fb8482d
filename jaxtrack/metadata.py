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
      "vehicle": "crh3",
      "line": "Beijing-Shanghai", "direction": "down", "date": "2026-11-03"
    }

Every field may be left out. ``units``, ``filters``, ``sensor``, ``position_error_m`` and
``vehicle`` are what the fit and the scan would otherwise take from the command line
(``--units``, ``--filter``, ``--sensor-offset-m``, ``--position-error-m``, ``--vehicle``):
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

__all__ = ["RecordMetadata", "read_metadata", "sidecar_of", "FIELDS", "RATE_TOLERANCE"]

FIELDS = ("units", "sample_rate_hz", "filters", "sensor", "position_error_m", "vehicle",
          "line", "direction", "date")
_SENSOR_FIELDS = ("offset_m", "car")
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
    position_error_m: float | None = None
    """m, the positions' standard error."""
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
               if f.name not in ("filters", "source") and getattr(self, f.name) is not None}
        if self.filters:
            out["filters"] = [flt.describe() for flt in self.filters]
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


def read_metadata(path: PathLike) -> RecordMetadata:
    """Read and check a record's JSON sidecar (see the module docstring).

    Args:
        path: the JSON file.

    Returns:
        A ``RecordMetadata``; an unreadable file, an unknown field, a value of the wrong
        type or outside its range raise ``ValueError`` naming the field.
    """
    from .vehicle import VEHICLES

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
    if "position_error_m" in data:
        out["position_error_m"] = _number(source, "position_error_m", data["position_error_m"],
                                          0.0)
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
