"""Measured car-body acceleration records: the CSV format (or Parquet, ``jaxtrack.parquet``),
its checks, speed and start position.

A record is what an accelerometer on the car body gives as the train passes a
suspected settlement: ``time_s`` and ``carbody_acc_m_s2`` (vertical, positive
downward), optionally ``position_m`` (the leading wheelset's position along the
track). Several accelerometers (the car-body floor at the centre and over each bogie)
come as several acceleration columns, named by ``read_record(channels=...)``; the record
then holds one row of ``acc`` per channel, and where each sits on the car body is the
fit's (``Experiment.from_record(sensor_offset=...)``). The acceleration may be in g instead (``carbody_acc_g``, or ``carbody_acc``
with ``units="g"``; ``STANDARD_GRAVITY`` m/s^2 each), and may hold a bias, a slow
drift or a DC-coupled sensor's 1 g: the fits and the scan profile them out
(``jaxtrack.inference.bias``). Every check raises ``ValueError`` naming the column,
the row and what is allowed; nothing is dropped or clipped.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import pathlib

import numpy as np
from jaxtyping import Float

from . import parquet
from ._types import PathLike, RealArrayLike
from .motion import Motion, smooth_motion

__all__ = ["Record", "read_record", "read_trajectory", "read_position_log", "write_record", "REQUIRED_COLUMNS", "MIN_SAMPLES",
           "MAX_POSITION_DEVIATION", "MAX_STEP_RATIO", "ACC_COLUMNS", "UNITS", "STANDARD_GRAVITY"]

REQUIRED_COLUMNS = ("time_s", "carbody_acc_m_s2")
OPTIONAL_COLUMNS = ("position_m",)
# the acceleration column, by its unit: m/s^2, g, or as ``units`` states
ACC_COLUMNS = {"carbody_acc_m_s2": "m/s2", "carbody_acc_g": "g", "carbody_acc": None}
UNITS = ("m/s2", "g")
STANDARD_GRAVITY = 9.80665  # m/s^2 per g (the 3rd CGPM, 1901; ISO 80000-3)
TRAJECTORY_COLUMNS = ("time_s", "position_m")  # a speed profile (jaxtrack synth --positions)
# A fit needs the passage itself sampled, not a handful of points: 20 samples is
# well under any real record (a 500 Hz accelerometer gives 20 samples in 40 ms).
MIN_SAMPLES = 20
# Accelerometers sample at a fixed rate (jitter of a few per cent at most): a time
# step more than 3 times the median one means samples are missing.
MAX_STEP_RATIO = 3.0
# A fit's model follows a cubic in time (constant jerk) through the record's smoothed
# motion (``motion``); where the two part by more than this (m), a fifth of a slab, the
# speed changes more than the model's motion follows and the record is refused (cut it
# shorter). A position with no stated error that lies this far from the smoothed motion
# is refused as a jump too.
MAX_POSITION_DEVIATION = 0.5


@dataclasses.dataclass(frozen=True)
class Record:
    """A checked record: times (s), accelerations (m/s^2), optional positions (m)."""

    time: Float[np.ndarray, " n"]
    """s, strictly increasing."""
    acc: Float[np.ndarray, " n"] | Float[np.ndarray, "channels n"]
    """m/s^2, car-body vertical acceleration, z down (the dynamic part): (n,) for one
    accelerometer, (channels, n) for several on one time base."""
    position: Float[np.ndarray, " n"] | None = None
    """m, the leading wheelset along the line, as measured."""
    source: str = "record"
    """For error messages: the file name."""
    position_error: float | None = None
    """m, the positions' standard error, if stated (GNSS, odometer); None: estimated from
    how far they scatter about the smoothed motion, and a position more than
    ``MAX_POSITION_DEVIATION`` from it refused."""
    motion: Motion | None = dataclasses.field(default=None, compare=False)
    """The smoothed motion of the whole record this one is part of (``smoothed``), if
    known: a window of a scanned line follows its line's motion, not one of its own."""
    position_drift: float | None = None
    """m, the RMS of the positions' slow drift (GNSS multipath, an odometer's slip: errors
    correlated over minutes, which no smoothing can tell from the motion itself), if
    stated; it adds to every position's uncertainty (``position_std``)."""
    position_scale_error: float | None = None
    """The standard deviation of the positions' scale (an odometer's calibration, e.g.
    0.001 for 0.1 %), if stated: a position ``d`` m from the record's first is ``scale x
    d`` off."""
    first_row: int = 2
    """The file row of the first sample, for errors (2: after a header row; later after a
    header block)."""

    def __post_init__(self):
        _check_series(self.time, self.acc, self.position, self.source, self.first_row)
        if self.position_error is not None and not (
                math.isfinite(self.position_error) and self.position_error > 0.0):
            raise ValueError(f"{self.source}: position_error must lie in (0, inf) m; got "
                             f"{self.position_error!r}")
        for name, value, hi in (("position_drift", self.position_drift, math.inf),
                                ("position_scale_error", self.position_scale_error, 0.1)):
            if value is not None and not (math.isfinite(value) and 0.0 <= value <= hi):
                raise ValueError(f"{self.source}: {name} must lie in [0, {hi:g}]"
                                 f"{' m' if name == 'position_drift' else ''}; got {value!r}")

    def position_std(self, t: RealArrayLike) -> np.ndarray:
        """m, the standard deviation of the smoothed position at times ``t`` (s): the
        smoothing's own (from the positions' white error, ``Motion.position_std``), the
        stated slow drift and the scale error times the distance from the first position,
        independent, in quadrature."""
        motion = self.smoothed_motion()
        var = motion.position_std(t) ** 2 + (self.position_drift or 0.0) ** 2
        if self.position_scale_error:
            x0 = float(motion.position(np.asarray(self.time[0])))
            var = var + (self.position_scale_error * (motion.position(t) - x0)) ** 2
        return np.sqrt(var)

    def smoothed_motion(self) -> Motion:
        """The leading wheelset's motion smoothed over the whole record (``jaxtrack.motion``):
        ``motion`` if this record has one, else fitted to ``position`` with
        ``position_error``."""
        if self.motion is not None:
            return self.motion
        if self.position is None:
            raise ValueError(f"{self.source} has no position_m column")
        return _smooth(self.time, self.position, error=self.position_error, source=self.source,
                       first_row=self.first_row)

    def in_chainage(self, offset: float = 0.0, scale: float = 1.0) -> Record:
        """This record with its positions ``offset + scale * position_m`` (m): an odometer's
        distance from the start as the line's chainage (its kilometre posts), ``scale``
        correcting the odometer's calibration (speeds scale with it)."""
        if not math.isfinite(offset):
            raise ValueError(f"the chainage offset must be finite (m); got {offset!r}")
        if not (math.isfinite(scale) and scale > 0.0):
            raise ValueError(f"the chainage scale must lie in (0, inf); got {scale!r}")
        if self.position is None:
            raise ValueError(f"{self.source} has no position_m column to put in chainage")
        if offset == 0.0 and scale == 1.0:
            return self
        error = None if self.position_error is None else scale * self.position_error
        drift = None if self.position_drift is None else scale * self.position_drift
        motion = None if self.motion is None else self.motion.in_chainage(offset, scale)
        return dataclasses.replace(self, position=offset + scale * self.position,
                                   position_error=error, motion=motion, position_drift=drift)

    @property
    def runs_backwards(self) -> bool:
        """Whether the positions fall over the record: a pass towards decreasing chainage
        (``mirrored``)."""
        return self.position is not None and bool(self.position[-1] < self.position[0])

    @property
    def mirror_point(self) -> float:
        """m, the default mirror of a pass towards decreasing chainage: its first plus its
        last position, so that ``mirrored`` keeps it on the stretch of line it covers."""
        if self.position is None:
            raise ValueError(f"{self.source} has no position_m column to mirror")
        return float(self.position[0] + self.position[-1])

    def mirrored(self, about: float) -> Record:
        """This record with its positions ``about - position_m`` (m): a pass towards
        decreasing chainage in the mirrored coordinate in which it runs forwards (the
        model's, ``Experiment.mirror``); errors, drift and scale error unchanged."""
        if not math.isfinite(about):
            raise ValueError(f"the mirror point must be finite (m); got {about!r}")
        if self.position is None:
            raise ValueError(f"{self.source} has no position_m column to mirror")
        motion = None if self.motion is None else self.motion.in_chainage(about, -1.0)
        return dataclasses.replace(self, position=about - self.position, motion=motion)

    def with_position_log(self, t: RealArrayLike, x: RealArrayLike, *,
                          error: float | None = None, source: str = "positions") -> Record:
        """This record with its positions from a separate log: fixes ``x`` (m) at times ``t``
        (s, the record's clock) at their own rate (GNSS, an odometer: 1-10 Hz, with
        dropouts), smoothed into one motion (``jaxtrack.motion``, ``error`` the fixes' stated
        standard error or None), which the record then holds and follows."""
        if self.position is not None:
            raise ValueError(f"{self.source} has a position_m column of its own; a separate "
                             f"position log ({source}) would stand beside it: give one")
        t, x = np.asarray(t, float), np.asarray(x, float)
        lo, hi = float(self.time[0]), float(self.time[-1])
        if lo < t[0] or hi > t[-1]:
            raise ValueError(f"{source} covers t = {t[0]:.6g} to {t[-1]:.6g} s; the samples of "
                             f"{self.source} run from {lo:.6g} to {hi:.6g} s: the position log "
                             "must span the record (same clock)")
        motion = _smooth(t, x, error=error, source=source)
        return dataclasses.replace(self, position=motion.position(self.time),
                                   position_error=error, motion=motion)

    def smoothed(self) -> Record:
        """This record with its positions replaced by its smoothed motion's (and holding it)."""
        motion = self.smoothed_motion()
        return dataclasses.replace(self, position=motion.position(self.time), motion=motion)

    def window(self, k: np.ndarray, shift: float = 0.0, source: str | None = None) -> Record:
        """The samples ``k`` (indices) as a record of their own, positions moved by
        ``-shift`` m, following this record's smoothed motion if it has one. The stated
        drift and scale error stay with this record: take positions' stds from its
        ``position_std`` (a window's own would measure the scale error from its start)."""
        return Record(time=self.time[k], acc=self.acc[..., k],
                      position=None if self.position is None else self.position[k] - shift,
                      source=self.source if source is None else source,
                      position_error=self.position_error,
                      motion=None if self.motion is None else self.motion.shifted(-shift))

    @property
    def n(self) -> int:
        return int(self.time.size)

    @property
    def n_channels(self) -> int | None:
        """Accelerometer channels of a several-channel record; None for one (``acc`` (n,))."""
        return None if np.ndim(self.acc) == 1 else int(np.shape(self.acc)[0])

    @property
    def values(self) -> int:
        """Acceleration values in all: samples x channels."""
        return int(np.size(self.acc))

    @property
    def elapsed(self) -> Float[np.ndarray, " n"]:
        """Times relative to the first sample (s): the model starts there."""
        return self.time - self.time[0]

    def is_uniform(self, rtol: float = 1e-6) -> bool:
        steps = np.diff(self.time)
        return bool(np.all(np.abs(steps - steps.mean()) <= rtol * steps.mean()))

    def check_no_gaps(self) -> None:
        """Refuse a record with samples missing: a time step over ``MAX_STEP_RATIO`` times
        the median step, with the rows named."""
        steps = np.diff(self.time)
        typical = float(np.median(steps))
        big = steps > MAX_STEP_RATIO * typical
        if big.any():
            row = int(np.argmax(big))
            raise ValueError(
                f"{self.source}: a gap in time_s: {steps[row]:.6g} s between rows "
                f"{row + self.first_row} and {row + self.first_row + 1} ({float(self.time[row])!r} s, {float(self.time[row + 1])!r} s), more than "
                f"{MAX_STEP_RATIO:g} times the median step {typical:.6g} s ({int(big.sum())} "
                "gap(s) in all); samples are missing there: fit the parts on either side as "
                "separate records")

    def kinematics(self, speed: float | None = None,
                   x0: float | None = None) -> tuple[float, float, float, float]:
        """``(speed, x0, acceleration, jerk)`` of the leading wheelset at the first sample (m/s,
        m, m/s^2, m/s^3): the motion ``x(t) = x0 + speed t + acceleration t^2/2 + jerk t^3/6``
        the model follows.

        With positions in the record, the least-squares cubic (fewer terms for short
        records) through its smoothed motion (``smoothed_motion``: the positions are
        measurements, scattered by their error); given ``speed`` / ``x0`` must agree
        with it. Refused, with the row: a position that the positions' error does not
        explain (a jump, an odometer reset; ``jaxtrack.motion``), a cubic that departs
        from the smoothed motion by more than ``MAX_POSITION_DEVIATION`` (a speed that
        changes more than the model follows), and positions going backwards (a smoothed
        speed that is not positive throughout). Without positions, ``speed`` and ``x0``
        must be given and the speed is constant.
        """
        if self.position is None:
            if speed is None:
                raise ValueError(f"{self.source} has no position_m column, so the speed must be "
                                 "given (--speed-kmh)")
            if x0 is None:
                raise ValueError(f"{self.source} has no position_m column, so x0 (the leading "
                                 "wheelset's position at the first sample) must be given (--x0-m)")
            return float(speed), float(x0), 0.0, 0.0
        t, x = self.elapsed, self.smoothed_motion().position(self.time)
        degree = min(3, self.n // 10)
        scale = max(float(t[-1]), 1e-12)
        coef = np.polynomial.polynomial.polyfit(t / scale, x, degree)
        coef = np.concatenate([coef, np.zeros(4 - coef.size)]) / scale ** np.arange(4)
        smooth = np.polynomial.polynomial.polyval(t, coef)
        dev = np.abs(x - smooth)
        if dev.max() > MAX_POSITION_DEVIATION:
            row = int(np.argmax(dev))
            raise ValueError(
                f"{self.source}: the model's motion (a cubic in time) departs from the smoothed "
                f"positions by {dev.max():.3g} m at row {row + self.first_row}: the speed changes more than a "
                f"cubic follows (cut the record shorter); at most {MAX_POSITION_DEVIATION:g} m")
        x0_fit, v0, acc, jerk = coef[0], coef[1], 2.0 * coef[2], 6.0 * coef[3]
        v = v0 + acc * t + 0.5 * jerk * t**2
        if np.min(v) <= 0.0:
            row = int(np.argmin(v))
            raise ValueError(f"{self.source}: position_m must increase with time (the train "
                             f"runs in +x; a pass towards decreasing chainage runs in its "
                             f"mirror, Record.mirrored); its smoothed speed is {v[row]:.3g} m/s "
                             f"at row {row + self.first_row}")
        for name, given, fitted, unit, tol in (("speed", speed, v0, "m/s", 0.01 * v0),
                                               ("x0", x0, x0_fit, "m", MAX_POSITION_DEVIATION)):
            if given is not None and abs(float(given) - fitted) > tol:
                raise ValueError(f"{name} = {float(given):g} {unit} disagrees with the record's "
                                 f"position_m column, which gives {fitted:.6g} {unit}")
        return float(v0), float(x0_fit), float(acc), float(jerk)

    def speed_range(self, speed: float | None = None,
                    x0: float | None = None) -> tuple[float, float]:
        """(lowest, highest) speed of the leading wheelset over the record (m/s)."""
        v0, _, acc, jerk = self.kinematics(speed, x0)
        return speed_range(self.elapsed, v0, acc, jerk)


def _smooth(t, x, *, error, source, first_row=2) -> Motion:
    """``smooth_motion`` of positions that rise or (a pass towards decreasing chainage)
    fall over the record."""
    sign = -1.0 if x[-1] < x[0] else 1.0
    motion = smooth_motion(t, sign * x, error=error, source=source,
                           unstated_limit=MAX_POSITION_DEVIATION, first_row=first_row)
    return motion if sign > 0 else motion.in_chainage(0.0, -1.0)


def speed_range(t: RealArrayLike, v0: float, acc: float, jerk: float) -> tuple[float, float]:
    """(lowest, highest) of the cubic motion's speed v0 + acc t + jerk t^2 / 2 over ``t`` (m/s)."""
    v = v0 + acc * np.asarray(t) + 0.5 * jerk * np.asarray(t) ** 2
    return float(np.min(v)), float(np.max(v))


def _check_series(time, acc, position, source, first_row=2):
    time, acc = np.asarray(time), np.asarray(acc)
    if acc.ndim == 2:
        if acc.shape[0] < 1:
            raise ValueError(f"{source}: a several-channel record needs at least one channel; "
                             f"got acc of shape {acc.shape}")
        channels = [(f"carbody_acc_m_s2 (channel {k + 1})", a) for k, a in enumerate(acc)]
    else:
        channels = [("carbody_acc_m_s2", acc)]
    for name, arr in (("time_s", time), *channels, ("position_m", position)):
        if arr is None:
            continue
        arr = np.asarray(arr)
        if arr.ndim != 1 or arr.shape != time.shape:
            raise ValueError(f"{source}: {name} must be a 1-D series as long as time_s "
                             f"({time.shape}); got shape {arr.shape}")
        bad = ~np.isfinite(arr)
        if bad.any():
            row = int(np.argmax(bad))
            raise ValueError(f"{source}: {name} must be finite; row {row + first_row} holds {float(arr[row])!r} "
                             f"({int(bad.sum())} non-finite value(s) in all)")
    if time.size < MIN_SAMPLES:
        raise ValueError(f"{source}: too few samples: {time.size}; a record needs at least "
                         f"{MIN_SAMPLES}")
    steps = np.diff(time)
    if np.any(steps <= 0.0):
        row = int(np.argmax(steps <= 0.0)) + 1
        raise ValueError(f"{source}: time_s must be strictly increasing; row {row + first_row} "
                         f"({float(time[row])!r} s) does not follow row {row + first_row - 1} "
                         f"({float(time[row - 1])!r} s)")


def read_record(path: PathLike, units: str | None = None,
                channels: tuple[str, ...] | None = None) -> Record:
    """Read and check a record CSV (header row, then one sample per row) or Parquet file
    (``parquet.SUFFIXES``: the same columns).

    Args:
        path: the CSV or Parquet file (columns ``time_s``; the acceleration as ``carbody_acc_m_s2``,
            ``carbody_acc_g`` or ``carbody_acc``; optionally ``position_m``).
        units: the acceleration's unit, ``"m/s2"`` or ``"g"`` (one g is
            ``STANDARD_GRAVITY`` m/s^2): needed for a ``carbody_acc`` column, and where
            given it must agree with a column named for its unit.
        channels: the acceleration columns of a several-accelerometer record, in the
            order the fit's sensor offsets name them (two or more); a column whose name
            ends in ``_m_s2`` or ``_g`` is in that unit, any other in ``units``. None:
            the one acceleration column above.

    Returns:
        A ``Record`` in m/s^2 (``acc`` (channels, n) with ``channels``); a missing column, a
        cell that is not a finite number, times that do not increase, units that are
        unknown or contradict the column raise ``ValueError`` naming them.
    """
    if units is not None and units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}; got {units!r}")
    if channels is not None:
        return _read_channels(path, units, tuple(channels))
    cols, source, first = _read_columns(path, ("time_s",),
                                        tuple(ACC_COLUMNS) + OPTIONAL_COLUMNS, "record")
    found = [c for c in ACC_COLUMNS if c in cols]
    if len(found) != 1:
        raise ValueError(f"{source} needs one acceleration column, {' or '.join(ACC_COLUMNS)}; "
                         f"it has {', '.join(found) if found else 'none'}")
    column = found[0]
    scale = _unit_scale(source, column, ACC_COLUMNS[column], units)
    return Record(time=np.asarray(cols["time_s"]), acc=scale * np.asarray(cols[column]),
                  position=np.asarray(cols["position_m"]) if "position_m" in cols else None,
                  source=source, first_row=first)


def _unit_scale(source, column, unit, units):
    """m/s^2 per unit of ``column``, whose name says ``unit`` (None: it does not)."""
    if unit is None and units is None:
        raise ValueError(f"{source}: the column {column} does not say its unit: give units "
                         f"(--units {' or --units '.join(UNITS)}) or name it {column}_m_s2 or "
                         f"{column}_g")
    if unit is not None and units is not None and units != unit:
        raise ValueError(f"{source}: units {units!r} contradict the column {column}, which is "
                         f"in {unit}")
    return STANDARD_GRAVITY if (unit or units) == "g" else 1.0


def _read_channels(path, units, channels):
    if len(channels) < 2:
        raise ValueError(f"channels names the acceleration columns of a several-accelerometer "
                         f"record (two or more); got {list(channels)}: for one, leave it out")
    dup = sorted({c for c in channels if channels.count(c) > 1})
    if dup:
        raise ValueError(f"channels names the column(s) {', '.join(dup)} more than once")
    for c in channels:
        if c in ("time_s", "position_m"):
            raise ValueError(f"channels: {c} is not an acceleration column")
    cols, source, first = _read_columns(path, ("time_s",) + channels, OPTIONAL_COLUMNS,
                                        "record")
    acc = []
    for c in channels:
        unit = "g" if c.endswith("_g") else "m/s2" if c.endswith("_m_s2") else None
        acc.append(_unit_scale(source, c, unit, units) * np.asarray(cols[c]))
    return Record(time=np.asarray(cols["time_s"]), acc=np.stack(acc),
                  position=np.asarray(cols["position_m"]) if "position_m" in cols else None,
                  source=source, first_row=first)


def read_trajectory(path: PathLike) -> tuple[Float[np.ndarray, " n"], Float[np.ndarray, " n"]]:
    """``(t, x)``: a speed profile's CSV (``time_s``, ``position_m`` of the leading wheelset),
    checked: at least two rows, finite, both columns increasing."""
    cols, source, first = _read_columns(path, TRAJECTORY_COLUMNS, (), "trajectory")
    t, x = np.asarray(cols["time_s"]), np.asarray(cols["position_m"])
    if t.size < 2:
        raise ValueError(f"{source}: a trajectory needs at least two rows; got {t.size}")
    for name, arr in (("time_s", t), ("position_m", x)):
        bad = np.flatnonzero(np.diff(arr) <= 0.0)
        if bad.size:
            row = int(bad[0]) + 1
            raise ValueError(f"{source}: {name} must increase (the train runs forward); row "
                             f"{row + first} ({float(arr[row])!r}) does not pass row "
                             f"{row + first - 1} "
                             f"({float(arr[row - 1])!r})")
    return t, x


def read_position_log(path: PathLike) -> tuple[Float[np.ndarray, " n"], Float[np.ndarray, " n"]]:
    """``(t, x)``: a position log's CSV (``time_s``, ``position_m``: the leading wheelset's
    fixes at the log's own rate), checked: at least four rows, finite, times increasing.
    The positions are measurements, checked where they are smoothed (a jump of many
    errors, running backwards)."""
    cols, source, first = _read_columns(path, TRAJECTORY_COLUMNS, (), "position log")
    t, x = np.asarray(cols["time_s"]), np.asarray(cols["position_m"])
    if t.size < 4:
        raise ValueError(f"{source}: a position log needs at least four fixes; got {t.size}")
    bad = np.flatnonzero(np.diff(t) <= 0.0)
    if bad.size:
        row = int(bad[0]) + 1
        raise ValueError(f"{source}: time_s must increase; row {row + first} ({float(t[row])!r} s) "
                         f"does not follow row {row + first - 1} ({float(t[row - 1])!r} s)")
    return t, x


def _read_columns(path, required, optional, what):
    """``(columns, source, first_row)``: the ``required`` and present ``optional`` columns of a
    record CSV or Parquet file, checked; ``first_row`` is the file row of the first sample."""
    if parquet.is_parquet(path):
        source = pathlib.Path(path).name
        wanted = _wanted(source, parquet.column_names(path, what), required, optional)
        return parquet.read_numeric(path, wanted), source, 1
    path = pathlib.Path(path)
    source = path.name
    if not path.is_file():
        raise ValueError(f"{what} file {str(path)!r} does not exist")
    try:
        # utf-8-sig: spreadsheet exports often start with a byte-order mark
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError as err:
        raise ValueError(f"{source} is not a UTF-8 text CSV ({err.reason} at byte "
                         f"{err.start})") from None
    while rows and not any(cell.strip() for cell in rows[-1]):
        rows.pop()  # blank lines at the end of the file hold no samples
    block = 0  # a header block of '#' lines above the header (metadata.read_header_block)
    while block < len(rows) and rows[block] and rows[block][0].lstrip().startswith("#"):
        block += 1
    rows = rows[block:]
    if not rows:
        raise ValueError(f"{source} is empty; it needs a header with the columns "
                         f"{', '.join(required)}")
    header = [h.strip() for h in rows[0]]
    wanted = _wanted(source, header, required, optional)
    cols = {c: [] for c in wanted}
    for i, row in enumerate(rows[1:], start=block + 2):
        if not any(cell.strip() for cell in row):
            raise ValueError(f"{source}: row {i} is empty")
        if len(row) != len(header):
            raise ValueError(f"{source}: row {i} has {len(row)} cells; the header has "
                             f"{len(header)}")
        for c in wanted:
            cell = row[header.index(c)].strip()
            try:
                value = float(cell)
            except ValueError:
                raise ValueError(f"{source}: row {i}, column {c}: {cell!r} is not a number"
                                 ) from None
            if not math.isfinite(value):
                raise ValueError(f"{source}: row {i}, column {c} must be finite; got {cell!r}")
            cols[c].append(value)
    return cols, source, block + 2


def _wanted(source, header, required, optional):
    """The columns of ``header`` to read: every ``required`` one (else an error naming the
    missing ones) and the ``optional`` ones present, none of them twice."""
    missing = [c for c in required if c not in header]
    if missing:
        also = f" (optionally {', '.join(optional)})" if optional else ""
        raise ValueError(f"{source} is missing the column(s) {', '.join(missing)}; its header is "
                         f"{', '.join(header) or '(empty)'}, and it needs "
                         f"{', '.join(required)}{also}")
    dup = sorted({h for h in header if header.count(h) > 1 and h in required + optional})
    if dup:
        raise ValueError(f"{source}: the column(s) {', '.join(dup)} appear more than once")
    return [c for c in required + optional if c in header]


def write_record(path: PathLike, record: Record,
                 channels: tuple[str, ...] | None = None, metadata: dict | None = None) -> None:
    """Write ``record`` in the format ``read_record`` reads (full float64 precision).

    Args:
        path: where to write it: a CSV, or a Parquet file where its suffix says so
            (``parquet.SUFFIXES``).
        record: a ``Record``.
        channels: a several-channel record's column names (m/s^2), one per channel;
            default ``carbody_acc_<k>_m_s2``.
        metadata: a sidecar's fields (``jaxtrack.metadata``) to state in the file itself:
            a CSV's header block, a Parquet file's metadata. None: none.
    """
    columns = {"time_s": record.time}
    if record.n_channels is None:
        columns["carbody_acc_m_s2"] = record.acc
    else:
        names = (tuple(f"carbody_acc_{k}_m_s2" for k in range(record.n_channels))
                 if channels is None else tuple(channels))
        if len(names) != record.n_channels or len(set(names)) != len(names):
            raise ValueError(f"channels: {record.n_channels} distinct column names needed; got "
                             f"{list(names)}")
        columns.update(zip(names, record.acc))
    if record.position is not None:
        columns["position_m"] = record.position
    if parquet.is_parquet(path):
        parquet.write_columns(path, columns, metadata)
        return
    with open(path, "w", newline="") as fh:
        for name, value in (metadata or {}).items():
            fh.write(f"# {name}: {json.dumps(value)}\n")
        w = csv.writer(fh)
        w.writerow(columns)
        for row in zip(*columns.values()):
            w.writerow([repr(float(v)) for v in row])
