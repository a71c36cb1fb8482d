"""What a record's options and metadata state before a fit or scan reads it: its positions
(a separate log, their errors, chainage), the acquisition's filters, several channels, and
the sidecar or header block that may state all of these instead of the command line."""

from __future__ import annotations

import argparse
import dataclasses
import math
import pathlib


def stated_positions(record, args):
    """``record`` with the positions' error that ``--position-error-m`` states (m), in the
    chainage that ``--chainage-offset-m`` / ``--chainage-scale`` give (scan); from the
    separate log ``--positions`` gives, if it does."""
    from ..record import read_position_log

    log = getattr(args, "positions", None)
    if log is not None:
        record = record.with_position_log(*read_position_log(log), error=args.position_error_m,
                                          source=pathlib.Path(log).name)
    elif args.position_error_m is not None:
        if record.position is None:
            raise ValueError(f"--position-error-m: {record.source} has no position_m column")
        record = dataclasses.replace(record, position_error=args.position_error_m)
    stated = {"position_drift": getattr(args, "position_drift_m", None),
              "position_scale_error": getattr(args, "odometer_scale_error", None)}
    stated = {k: v for k, v in stated.items() if v is not None}
    if stated:
        if record.position is None:
            raise ValueError(f"--position-drift-m, --odometer-scale-error: {record.source} "
                             "has no positions")
        record = dataclasses.replace(record, **stated)
    if (getattr(args, "chainage_offset_m", 0.0), getattr(args, "chainage_scale", 1.0)) != (0.0, 1.0):
        record = record.in_chainage(args.chainage_offset_m, args.chainage_scale)
    return record


def acquisition_filters(args):
    """The acquisition's filters (``acquisition.Filter``): the sidecar's, else ``--filter``'s."""
    from ..acquisition import parse_filter

    stated = getattr(args, "acquisition", None)
    return stated if stated is not None else tuple(parse_filter(s) for s in args.filter or ())


def channels_of(args):
    """A several-accelerometer record's ``((column, offset_m), ...)`` from ``--channel`` or
    its sidecar; None for one channel."""
    stated = getattr(args, "channels_stated", None)
    if stated:
        return stated
    given = getattr(args, "channel", None)
    if not given:
        return None
    out = []
    for spec in given:
        column, sep, offset = spec.rpartition(":")
        try:
            value = float(offset)
        except ValueError:
            value = math.nan
        if not sep or not column or not math.isfinite(value):
            raise ValueError(f"--channel must be COLUMN:OFFSET_M (the acceleration column and "
                             f"its position ahead of the car-body centre, m); got {spec!r}")
        out.append((column, value))
    if len(out) < 2:
        raise ValueError("--channel names the columns of a several-accelerometer record: give "
                         "it once per channel (two or more); for one, --sensor-offset-m")
    if "sensor_offset_m" in getattr(args, "given", ()):
        raise ValueError("--sensor-offset-m: with --channel each channel gives its own offset")
    return tuple(out)


def with_metadata(args, path):
    """``(args, metadata)``: the record's metadata (``--metadata``, else ``NAME.meta.json``
    beside it, else the CSV's header block, if there is one) read, and what it states taken
    as the options it stands for; an option the command line gave that disagrees with it
    is refused, and so is a header block beside a sidecar."""
    from ..metadata import read_header_block, read_metadata, sidecar_of

    given = getattr(args, "given", frozenset())
    found = sidecar_of(path)
    source = args.metadata if args.metadata is not None else (found if found.is_file() else None)
    header = read_header_block(path)
    if header is not None and source is not None:
        raise ValueError(f"{pathlib.Path(path).name} states its metadata in {header.source} and "
                         f"in {pathlib.Path(source).name}: give it in one place")
    args = argparse.Namespace(**{**vars(args), "sensor_car": getattr(args, "sensor_car", 0)})
    if source is None and header is None:
        return args, None
    meta = read_metadata(source) if header is None else header
    for dest, option, value, field in (
            ("units", "--units", meta.units, "units"),
            ("position_error_m", "--position-error-m", meta.position_error_m,
             "position_error_m"),
            ("position_drift_m", "--position-drift-m", meta.position_drift_m,
             "position_drift_m"),
            ("odometer_scale_error", "--odometer-scale-error", meta.odometer_scale_error,
             "odometer_scale_error"),
            ("sensor_offset_m", "--sensor-offset-m", meta.sensor_offset_m, "sensor.offset_m"),
            ("vehicle", "--vehicle", meta.vehicle, "vehicle")):
        if value is None:
            continue
        if dest in given and getattr(args, dest) != value:
            raise ValueError(f"{option} {getattr(args, dest)} disagrees with {meta.source}'s "
                             f"{field} = {value}")
        setattr(args, dest, value)
    if meta.sensor_car is not None:
        args.sensor_car = meta.sensor_car
    if meta.sensor_offset_m is not None and "channel" in given:
        raise ValueError(f"--channel: {meta.source} states one sensor (sensor.offset_m); a "
                         "several-channel record states its channels there instead")
    if meta.channels:
        if "channel" in given and channels_of(args) != meta.channels:
            raise ValueError(f"--channel {' --channel '.join(args.channel)} disagrees with "
                             f"{meta.source}'s channels")
        if "sensor_offset_m" in given:
            raise ValueError(f"--sensor-offset-m: {meta.source} gives each channel's offset "
                             "in its channels")
        args.channels_stated = meta.channels
    if meta.filters:
        if "filter" in given and acquisition_filters(args) != meta.filters:
            raise ValueError(f"--filter {' --filter '.join(args.filter)} disagrees with "
                             f"{meta.source}'s filters ({'; '.join(f.describe() for f in meta.filters)})")
        args.acquisition = meta.filters
    return args, meta


def add_sensor_args(p):
    from ..inference.bias import BIAS_MODELS
    from ..record import UNITS

    p.add_argument("--metadata", default=None, metavar="JSON",
                   help="the record's metadata (units, sample rate, filters, sensor position, "
                        "position error, vehicle, line, direction, date; docs \"Record "
                        "metadata\"); default: NAME.meta.json beside NAME.csv, if there is one")
    p.add_argument("--units", choices=UNITS, default=None,
                   help="the acceleration column's unit, m/s2 or g (9.80665 m/s^2; a "
                        "DC-coupled record's 1 g is a bias, see --bias): needed for a column "
                        "named carbody_acc; carbody_acc_m_s2 and carbody_acc_g say their own")
    p.add_argument("--bias", choices=BIAS_MODELS, default=None,
                   help="the accelerometer's bias, profiled out of every comparison and "
                        "reported: drift (default: a bias drifting linearly over each window), "
                        "constant, or none (the record's mean is then information; the default "
                        "with --band-hz, which removes it)")
    p.add_argument("--channel", action="append", default=None, metavar="COLUMN:OFFSET_M",
                   help="a several-accelerometer record (fit): an acceleration column and where "
                        "its sensor sits ahead of the car-body centre (m), once per channel, "
                        "e.g. --channel acc_centre_g:0 --channel acc_front_g:8.75; all channels "
                        "are fitted under one likelihood (a name ending _g or _m_s2 says its "
                        "unit, else --units)")
    p.add_argument("--filter", action="append", default=None, metavar="KIND:HZ[:ORDER[:PHASE]]",
                   help="a filter the acquisition applied to the record, applied to the model "
                        "too (repeat for several): highpass or lowpass, its cutoff (Hz), its "
                        "Butterworth order (default 2), causal (default: as a recorder runs "
                        "it live) or zero (forwards and backwards); e.g. --filter highpass:0.5 "
                        "--filter lowpass:100:4")


def add_position_args(p, *, chainage=False):
    p.add_argument("--positions", default=None, metavar="CSV",
                   help="the record's positions as a separate log (time_s, position_m on the "
                        "record's clock, at its own rate: GNSS or odometer fixes, 1-10 Hz, "
                        "dropouts allowed), smoothed into the motion the record follows; for a "
                        "record without position_m")
    p.add_argument("--position-error-m", type=float, default=None,
                   help="standard error of the record's position_m (m; GNSS or odometer, "
                        "e.g. 0.4): the positions are then smoothed as measurements with it, a "
                        "position refused only past 6 times it, and the smoothed position's "
                        "uncertainty added to each centre's (default: estimated from the "
                        "positions' scatter, a position 0.5 m off the smoothed motion refused)")
    p.add_argument("--position-drift-m", type=float, default=None,
                   help="RMS of the positions' slow drift (m; GNSS multipath, odometer slip: "
                        "errors correlated over minutes that smoothing cannot tell from the "
                        "motion), added to each centre's uncertainty (default: none stated)")
    p.add_argument("--odometer-scale-error", type=float, default=None,
                   help="standard deviation of the positions' scale (a fraction: 0.001 is an "
                        "odometer calibrated to 0.1 %%), times the distance from the record's "
                        "first position, added to each centre's uncertainty (default: none)")
    if not chainage:  # a fit's model track lies where its record's positions are
        return
    p.add_argument("--chainage-offset-m", type=float, default=0.0,
                   help="the line's chainage (m) where position_m is 0: positions, and every "
                        "centre reported, become OFFSET + SCALE x position_m (default 0)")
    p.add_argument("--chainage-scale", type=float, default=1.0,
                   help="metres of line per metre of position_m (an odometer's calibration; "
                        "default 1)")
