"""The record commands: synthesise a record, fit a settlement to one, scan a long one."""

from __future__ import annotations

import dataclasses
import pathlib
import sys

import numpy as np

from .options import (
    KMH,
    NOT_CONVERGED,
    add_model_args,
    add_smooth_width_arg,
    add_vehicle_arg,
    float_list,
    model_setup,
    paper_case,
    parse_grid,
    vehicle_of,
)
from .record_inputs import (
    acquisition_filters,
    add_position_args,
    add_sensor_args,
    channels_of,
    stated_positions,
    with_metadata,
)


def _cmd_synth(args) -> int:
    import jax

    from .. import CosineSettlement, SettlementSum
    from ..contact import contact_law
    from ..record import write_record

    amps = float_list(args.amplitude_mm, "--amplitude-mm")
    waves = float_list(args.wavelength_m, "--wavelength-m")
    centres = float_list(args.centre_m, "--centre-m")
    if not len(amps) == len(waves) == len(centres):
        raise ValueError("--amplitude-mm, --wavelength-m and --centre-m must list the same "
                         f"number of cosines; got {len(amps)}, {len(waves)} and {len(centres)}")
    parts = tuple(CosineSettlement(1e-3 * a, w, c) for a, w, c in zip(amps, waves, centres))
    settlement = parts[0] if len(parts) == 1 else SettlementSum(parts)
    track, modes, dt = model_setup(args)
    key_irr, key_noise = jax.random.split(jax.random.PRNGKey(args.seed))
    contact = contact_law(args.contact, args.smooth_width_mm * 1e-3)
    if args.positions is not None:
        record = _synth_line(args, settlement, track, modes, dt, contact, key_irr, key_noise)
        v = np.diff(record.position) / np.diff(record.time)
        parts_note = (f"over {record.position[-1] - record.position[0]:.6g} m of line (a track "
                      f"segment moving with the train) following {args.positions} "
                      f"({KMH * v.min():.4g}-{KMH * v.max():.4g} km/h),")
    elif args.line_m is not None:
        record = _synth_line(args, settlement, track, modes, dt, contact, key_irr, key_noise)
        parts_note = f"over {args.line_m:g} m of line (a track segment moving with the train)"
    else:
        record = _synth_section(args, settlement, track, modes, dt, contact, key_irr, key_noise)
        parts_note = "on the track"
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_record(out, record)
    braking = f" braking at {args.braking_m_s2:g} m/s^2," if args.braking_m_s2 else ""
    kinematics = "" if args.positions else f" {args.speed_kmh:g} km/h at x0,{braking}"
    print(f"synthetic record: {len(parts)} cosine(s) {parts_note}{kinematics} noise {args.noise:g} x RMS, irregularity {args.irregularity}, "
          f"{record.n} samples at {args.rate_hz:g} Hz over {record.elapsed[-1]:.3f} s; peak "
          f"|acc| {np.abs(record.acc).max():.4g} m/s^2")
    print(f"wrote {out}")
    return 0


def _synth_line(args, settlement, track, modes, dt, contact, key_irr, key_noise):

    from ..dynamics import DEFAULT_SPEED, DEFAULT_X0
    from ..line import synthesize_line
    from ..record import read_trajectory

    if args.duration_s is not None:
        raise ValueError("--duration-s and --line-m (or --positions) exclude each other: a "
                         "line record lasts until the leading wheelset has run --line-m")
    if args.positions is not None:
        given = [flag for flag, on in (("--line-m", args.line_m is not None),
                                       ("--speed-kmh", args.speed_kmh != KMH * DEFAULT_SPEED),
                                       ("--x0-m", args.x0_m != DEFAULT_X0),
                                       ("--braking-m-s2", args.braking_m_s2 != 0.0)) if on]
        if given:
            raise ValueError(f"--positions gives the motion: leave out {', '.join(given)}")
        motion = {"trajectory": read_trajectory(args.positions)}
    else:
        motion = {"speed": args.speed_kmh / KMH, "length": args.line_m, "x0": args.x0_m,
                  "acceleration": -args.braking_m_s2}
    record = synthesize_line(
        settlement, **motion, key=key_noise, rate=args.rate_hz, noise=args.noise, track=track, vehicle=vehicle_of(args),
        modes=modes, dt=dt, contact=contact, sensor_offset=args.sensor_offset_m,
        irregularity_key=key_irr if args.irregularity == "chinese-hsr" else None)
    return dataclasses.replace(record, position=None) if args.no_position else record


def _synth_section(args, settlement, track, modes, dt, contact, key_irr, key_noise):
    from .. import sample_irregularity
    from ..inference.experiment import synthesize

    irregularity = None
    if args.irregularity == "chinese-hsr":
        irregularity = sample_irregularity(key_irr, track.x_start, track.x_end)
    return synthesize(settlement, speed=args.speed_kmh / KMH, key=key_noise, x0=args.x0_m,
                      duration=args.duration_s, rate=args.rate_hz, noise=args.noise,
                      irregularity=irregularity, track=track, vehicle=vehicle_of(args),
                      modes=modes, dt=dt, contact=contact,
                      sensor_offset=args.sensor_offset_m, with_position=not args.no_position,
                      acceleration=-args.braking_m_s2)


def _track_for(record, track, joint):
    """The model track of ``record``: ``track``, or for a pass towards decreasing chainage
    (``Experiment.from_record`` mirrors it about its first plus last position) the track
    with its slab joints mirrored, so that every pass meets the joints where the line has
    them (``--joint-m``, or the layout's own from ``x_start``)."""
    if not record.runs_backwards:
        return track
    about = record.mirror_point
    return track.with_joint_at(about - (track.x_start if joint is None else joint))


def _parse_profile(spec):
    if spec in ("cosine", "free"):
        return spec, 1
    if spec.startswith("cosines:"):
        try:
            k = int(spec.split(":", 1)[1])
        except ValueError:
            k = 0
        if k >= 1:
            return "cosine", k
    raise ValueError(f"--profile must be cosine, cosines:K (K >= 1 whole) or free; got {spec!r}")


def _range(spec, option):
    values = parse_grid(spec.replace(":", ",") if spec.count(":") == 1 else spec, option)
    if values.size != 2 or values[1] <= values[0]:
        raise ValueError(f"{option} must be LO:HI with HI > LO; got {spec!r}")
    return float(values[0]), float(values[1])


def _speeds(exp) -> str:
    lo, hi = (KMH * v for v in exp.speed_range)
    return f"{lo:.4g} km/h" if hi - lo < 0.05 else f"{lo:.4g}-{hi:.4g} km/h"


def _cmd_fit(args) -> int:
    from ..contact import SmoothContact
    from ..dynamics import DEFAULT_SPEED, DEFAULT_X0
    from ..inference.experiment import Experiment, passes_of
    from ..inference.fitting import fit
    from ..inference.profiles import CosineProfile, FreeProfile
    from ..record import read_record
    from ..summary import write_fit

    kind, count = _parse_profile(args.profile)
    if args.bootstrap and (kind != "cosine" or args.noise == "white"):
        raise ValueError("--bootstrap draws rails at the correlated-noise fit's irregularity "
                         "level: a cosine profile and --noise correlated or independent")
    if args.align_passes and (len(args.record) < 2 or kind != "cosine" or args.noise == "white"):
        raise ValueError("--align-passes lines up several records of a cosine profile under "
                         "the correlated noise model: give two or more records, a cosine "
                         "profile and --noise correlated or independent")
    track, modes, dt = model_setup(args)
    band = None if args.band_hz is None else _range(args.band_hz, "--band-hz")
    if band is not None and args.noise != "white":
        raise ValueError("--band-hz needs --noise white: the correlated noise model whitens "
                         "the full record")
    check_width = args.smooth_width_mm
    if not check_width > 0:
        raise ValueError(f"--smooth-width-mm must lie in (0, inf) mm; got {check_width:g}")
    if args.metadata is not None and len(args.record) > 1:
        raise ValueError("--metadata describes one record; give each of several records its "
                         "own sidecar (NAME.meta.json beside NAME.csv)")
    passes, metadata, top = [], [], args
    for path in args.record:  # several records: passes over the same section, one settlement
        args, meta = with_metadata(top, path)
        metadata.append(None if meta is None else meta.describe())
        channels = channels_of(args)
        record = stated_positions(read_record(
            path, units=args.units, channels=None if channels is None else
            tuple(c for c, _ in channels)), args)
        if meta is not None:
            meta.check_record(record)
        speed = None if args.speed_kmh is None else args.speed_kmh / KMH
        x0 = args.x0_m
        if record.position is None:
            assumed = []
            if speed is None:
                speed = DEFAULT_SPEED
                assumed.append(f"{KMH * DEFAULT_SPEED:g} km/h (--speed-kmh)")
            if x0 is None:
                x0 = DEFAULT_X0
                assumed.append(f"x0 = {DEFAULT_X0:g} m (--x0-m)")
            if assumed:
                # the fitted wavelength and centre scale with these: say so
                print(f"note: {record.source} has no position_m column; assuming "
                      f"{' and '.join(assumed)}")
        passes.append(Experiment.from_record(
            record, speed=speed, x0=x0, track=_track_for(record, track, args.joint_m),
            vehicle=vehicle_of(args), modes=modes, dt=dt,
            contact=SmoothContact(1e-3 * args.smooth_width_mm),
            sensor_offset=args.sensor_offset_m if channels is None else
            tuple(o for _, o in channels), sensor_car=args.sensor_car, band=band,
            bias=args.bias, filters=acquisition_filters(args)))
    if args.window_m is None:  # what every pass covers
        window = (max(e.coverage[0] for e in passes), min(e.coverage[1] for e in passes))
    else:
        window = _range(args.window_m, "--window-m")
    waves = _range(args.wavelength_range_m, "--wavelength-range-m")
    shortest = 2.0 * args.node_spacing_m if kind == "free" else waves[0]
    for e in passes:  # before the profile: its own checks say less
        try:
            e.check_window(window, shortest)
        except ValueError as err:
            raise ValueError(f"{e.record.source}: {err}" if len(passes) > 1 else str(err)) \
                from None
    if kind == "free":
        profile = FreeProfile(window, spacing=args.node_spacing_m, smoothness=args.smoothness_m)
    else:
        profile = CosineProfile(window, count=count, wavelength_range=waves)
    for e in passes:
        print(f"{e.record.source}: {e.record.n} samples over {e.record.elapsed[-1]:.3f} s, "
              f"{_speeds(e)}, x0 = {e.chainage(e.x0):.4g} m"
              + ("" if e.mirror is None else ", towards decreasing chainage"))
    print(f"fitting {args.profile} over [{window[0]:.4g}, {window[1]:.4g}] m "
          f"({profile.n_params} parameters) to {len(passes)} record(s), noise {args.noise}")
    start = None
    if args.start is not None:
        start = np.asarray(float_list(args.start, "--start"))
        # mm, m, m per cosine, or mm per node; a wrong count is fit()'s error to give
        scale = np.array([1e-3, 1.0, 1.0]) if kind == "cosine" else np.array([1e-3])
        if start.size % scale.size == 0:
            start = start * np.tile(scale, start.size // scale.size)
    exp = passes[0] if len(passes) == 1 else passes
    # one cosine under correlated noise: the GLS objective can have a second basin that the
    # least-squares optimum lies in (profiles.BASIN_SCALES)
    basins = ({"gls_starts": profile.basin_starts}
              if kind == "cosine" and count == 1 and args.noise != "white" else {})
    result = fit(exp, profile, noise=args.noise, start=start, method=args.method,
                 max_iter=args.max_iter, adam_steps=args.adam_steps, align=args.align_passes,
                 **basins)

    boot = None
    if args.bootstrap:
        from ..inference.bootstrap import bootstrap

        print(f"bootstrap over {args.bootstrap} rails ...")
        boot = bootstrap(exp, result.profile, result.params, result.noise, draws=args.bootstrap)
    summary = write_fit(args.out, result, exp, resolution=args.resolution, vehicle=args.vehicle,
                        metadata=metadata, bootstrap=boot)
    def sds(value):  # one std, one per cosine, or undetermined (None)
        return ", ".join("undetermined" if v is None else f"{v:.2g}"
                         for v in (value if isinstance(value, list) else [value]))

    for key in ("amplitude_mm", "wavelength_m", "centre_m"):
        vals, stds = np.atleast_1d(summary[key]), np.atleast_1d(summary[key + "_std"])
        shown = ", ".join(f"{v:.6g}" + ("" if s is None else f" ± {s:.2g}")
                          for v, s in zip(vals, stds))
        print(f"  {key:14s} {shown}  (± 1 std: {summary['uncertainty']['short']})")
        if boot is not None:
            print(f"  {'':14s} bootstrap std {sds(summary['bootstrap'][key + '_std'])}")
    for k, entry in enumerate(summary["passes"][1:] if result.offsets is not None else ()):
        print(f"  pass {k + 2} offset {entry['offset_m']:+.3f} ± {entry['offset_m_std']:.2g} m "
              "(added to its positions: the first pass's chainage)")
    for k, estimate in enumerate(passes_of(result.bias) if result.bias else ()):
        per = estimate.get("channels", [estimate] if estimate else [])
        for j, b in enumerate(per):
            drift = (f", drift {b['drift_m_s3']:.3g} ± {b['drift_m_s3_std']:.2g} m/s^3"
                     if "drift_m_s3" in b else "")
            where = ", ".join(([] if len(passes) == 1 else [f"pass {k + 1}"]) + (
                [] if len(per) == 1 else [f"channel {j + 1}"]))
            print(f"  sensor bias{f' ({where})' if where else ''} "
                  f"{b['bias_m_s2']:.4g} ± {b['bias_m_s2_std']:.2g} m/s^2{drift}")
    for row in summary.get("channels", {}).get("alone", []):
        print(f"  channel at {row['sensor_offset_m']:+g} m alone: amplitude ± "
              f"{sds(row['amplitude_mm_std'])} mm, wavelength ± {sds(row['wavelength_m_std'])} "
              f"m, centre ± {sds(row['centre_m_std'])} m")
    extra = " profile.csv," if kind == "free" else ""
    print(f"wrote {args.out}/fit.json,{extra} fit_acceleration.png, fit_profile.png")
    if not result.converged:
        print(f"jaxtrack: error: the fit did not converge ({result.reason}); raise --max-iter "
              "or start elsewhere (outputs written anyway)", file=sys.stderr)
        return NOT_CONVERGED
    return 0


def _cmd_scan(args) -> int:
    import jax

    from ..contact import SmoothContact
    from ..inference.bias import DEFAULT_BIAS
    from ..inference.scan import scan
    from ..record import read_record
    from ..summary import write_scan

    track, modes, dt = model_setup(args)
    if len(args.record) > 1:
        return _scan_passes(args, track, modes, dt)
    args.record = args.record[0]
    args, meta = with_metadata(args, args.record)
    if channels_of(args) is not None:
        raise ValueError("the scan runs on one accelerometer channel; several (--channel, or "
                         "the sidecar's channels) are for fit: scan one channel's record, then "
                         "fit each detection with every channel")
    record = stated_positions(read_record(args.record, units=args.units), args)
    if meta is not None:
        meta.check_record(record)
    print(f"{record.source}: {record.n} samples over {record.elapsed[-1]:.3f} s"
          + ("" if record.position is None else
             f", {record.position[0]:.6g} to {record.position[-1]:.6g} m"))
    result = scan(record, vehicle=vehicle_of(args), track=track, modes=modes, dt=dt,
                  contact=SmoothContact(1e-3 * args.smooth_width_mm),
                  sensor_offset=args.sensor_offset_m, sensor_car=args.sensor_car,
                  false_alarm_rate=args.false_alarm_per_km, calibration_km=args.calibration_km,
                  profile=args.profile, key=jax.random.PRNGKey(args.seed),
                  bias=DEFAULT_BIAS if args.bias is None else args.bias,
                  filters=acquisition_filters(args))
    write_scan(args.out, result, record, resolution=args.resolution, vehicle=args.vehicle,
               metadata=None if meta is None else meta.describe())
    km = result.info["length_km"]
    seconds = result.info["seconds"]["total"]
    print(f"{len(result.detections)} settlement(s) over {km:.3g} km (threshold: likelihood "
          f"ratio {result.threshold:.4g}, {result.false_alarm_rate:g} false alarms per km); "
          f"{seconds:.0f} s, {km / seconds * 60.0:.3g} km per minute")
    for row in result.detections:
        _print_settlement(row, f"LR {row['statistic']:.4g}, false-alarm probability "
                               f"{row['false_alarm_probability']:.3g}")
    print(f"wrote {args.out}/settlements.csv, scan.json, scan.png")
    return 0


def _scan_passes(args, track, modes, dt) -> int:
    """``jaxtrack scan a.csv b.csv ...``: repeated passes of one line (``scan_passes``)."""
    import jax

    from ..contact import SmoothContact
    from ..inference.bias import DEFAULT_BIAS
    from ..inference.scan import scan_passes
    from ..record import read_record
    from ..summary import write_scan_passes

    if getattr(args, "positions", None) is not None:
        raise ValueError("--positions: a position log is one record's; with several passes give "
                         "each record its position_m column")
    if args.metadata is not None:
        raise ValueError("--metadata describes one record; give each of several records its "
                         "own sidecar (NAME.meta.json beside NAME.csv)")
    records, filters, metas, stated = [], [], [], None
    for path in args.record:
        own, meta = with_metadata(args, path)
        if channels_of(own) is not None:
            raise ValueError(f"{path}: the scan runs on one accelerometer channel; several "
                             "(--channel, or the sidecar's channels) are for fit")
        sensor = (own.sensor_offset_m, own.sensor_car, own.vehicle)
        if stated is not None and sensor != stated:
            raise ValueError(f"{path}: its sensor (offset {sensor[0]:g} m, car {sensor[1]}, "
                             f"vehicle {sensor[2]}) differs from the first pass's (offset "
                             f"{stated[0]:g} m, car {stated[1]}, vehicle {stated[2]}): the "
                             "passes of one scan share one vehicle and sensor")
        stated = sensor
        record = stated_positions(read_record(path, units=own.units), own)
        if meta is not None:
            meta.check_record(record)
        print(f"{record.source}: {record.n} samples over {record.elapsed[-1]:.3f} s, "
              f"{record.position[0]:.6g} to {record.position[-1]:.6g} m"
              if record.position is not None else
              f"{record.source}: {record.n} samples over {record.elapsed[-1]:.3f} s")
        records.append(record)
        filters.append(tuple(acquisition_filters(own)))
        metas.append(None if meta is None else meta.describe())
    if args.profile != "cosine":
        raise ValueError(f"--profile {args.profile}: several passes are fitted with one cosine "
                         "per settlement (their offsets estimated with it)")
    result = scan_passes(records, vehicle=vehicle_of(own), track=track, modes=modes, dt=dt,
                         contact=SmoothContact(1e-3 * args.smooth_width_mm),
                         sensor_offset=own.sensor_offset_m, sensor_car=own.sensor_car,
                         false_alarm_rate=args.false_alarm_per_km,
                         calibration_km=args.calibration_km, key=jax.random.PRNGKey(args.seed),
                         bias=DEFAULT_BIAS if args.bias is None else args.bias,
                         filters=filters)
    write_scan_passes(args.out, result, records, resolution=args.resolution,
                      vehicle=own.vehicle, metadata=metas)
    print(f"{len(result.detections)} settlement(s) over {len(records)} passes (false-alarm "
          f"rate {result.false_alarm_rate:g} per km over them all); offsets "
          + ", ".join(f"{o:+.2f}" + ("" if not np.isfinite(sd) else f" +- {sd:.2g}")
                      for o, sd in zip(result.offsets[1:], result.offsets_std[1:])) + " m")
    if result.info.get("joint"):
        print(f"the passes' joint statistic: threshold LR {result.info['joint']['threshold']:.4g}, "
              f"{result.info['joint']['added']} settlement(s) found by it alone")
    for row in result.detections:
        found = (f"detected in passes {', '.join(str(p + 1) for p in row['passes_detected'])}"
                 if row["passes_detected"] else "detected by the passes together")
        _print_settlement(row, f"{found} (joint LR {row.get('joint_statistic', 0.0):.3g}), "
                               "fitted over "
                               f"{', '.join(str(p + 1) for p in row['passes_fitted']) or 'none'}")
    print(f"wrote {args.out}/settlements.csv, scan.json, scan_pass*.png")
    return 0


def _print_settlement(row, tail):
    sd = {c: "" if row.get(c) is None else f" +- {row[c]:.2g}"
          for c in ("centre_m_std", "amplitude_mm_std", "wavelength_m_std")}
    print(f"  {row['centre_m']:10.2f} m{sd['centre_m_std']}: {row['amplitude_mm']:.3g} mm"
          f"{sd['amplitude_mm_std']}, {row['wavelength_m']:.3g} m{sd['wavelength_m_std']}; "
          f"{tail}")


def synth_args(p):
    from ..dynamics import DEFAULT_SPEED, DEFAULT_X0
    from ..inference.experiment import DEFAULT_RATE

    paper = paper_case()
    p.add_argument("--amplitude-mm", default=f"{1e3 * paper['amplitude']:g}",
                   help="settlement amplitude (mm); a comma list gives a sum of cosines")
    p.add_argument("--wavelength-m", default=f"{paper['wavelength']:g}",
                   help="settlement wavelength (m), or a list")
    p.add_argument("--centre-m", default=f"{paper['centre']:g}",
                   help="centre of the section (m), or a list")
    p.add_argument("--contact", choices=("exact", "smooth"), default="exact",
                   help="subgrade contact law of the model that makes the record (default exact)")
    add_smooth_width_arg(p)
    p.add_argument("--speed-kmh", type=float, default=KMH * DEFAULT_SPEED, help="train speed (km/h)")
    p.add_argument("--x0-m", type=float, default=DEFAULT_X0,
                   help="leading wheelset position at the first sample (m)")
    p.add_argument("--braking-m-s2", type=float, default=0.0,
                   help="constant deceleration (m/s^2; negative: accelerating); --speed-kmh is "
                        "the speed at the first sample (default 0)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="record length (s; default: until the rear wheelset is 20 m past)")
    p.add_argument("--line-m", type=float, default=None,
                   help="a record over this many metres of line from --x0-m, settlements "
                        "anywhere on it: one continuous run on a track segment (--track-periods) "
                        "that moves with the train (jaxtrack.line; ~10 s per km at 300 km/h)")
    p.add_argument("--positions", default=None, metavar="CSV",
                   help="a line record (as --line-m) following the speed profile in CSV "
                        "(time_s, position_m of the leading wheelset: a planned or measured "
                        "run); the record spans its rows")
    p.add_argument("--rate-hz", type=float, default=DEFAULT_RATE, help="sampling rate (Hz)")
    p.add_argument("--noise", type=float, default=0.0,
                   help="Gaussian noise, standard deviation as a fraction of the clean "
                        "signal's RMS (0.05 = 5 %%)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of noise and irregularity")
    p.add_argument("--irregularity", choices=("none", "chinese-hsr"), default="none",
                   help="random vertical irregularity in the record (default none)")
    p.add_argument("--no-position", action="store_true",
                   help="leave out the position_m column")
    add_vehicle_arg(p)
    add_model_args(p)
    p.add_argument("--out", required=True,
                   help="output record: a CSV, or Parquet where it ends in .parquet")
    p.set_defaults(func=_cmd_synth)


def fit_args(p):
    from ..dynamics import DEFAULT_SPEED, DEFAULT_X0
    from ..inference.fitting import DEFAULT_ADAM_STEPS, DEFAULT_MAX_ITER, NOISE_MODELS
    from ..inference.profiles import (
        DEFAULT_NODE_SPACING,
        DEFAULT_SMOOTHNESS,
        DEFAULT_WAVELENGTH_RANGE,
    )

    p.add_argument("record", nargs="+",
                   help="CSV (or Parquet) with time_s, carbody_acc_m_s2 [, position_m]; several: "
                        "passes over the same section (each its own kinematics and noise "
                        "levels), fitted with one settlement")
    p.add_argument("--profile", default="cosine", help="cosine, cosines:K or free")
    p.add_argument("--speed-kmh", type=float, default=None,
                   help=f"train speed (km/h; default {KMH * DEFAULT_SPEED:g}, or from "
                        "position_m when present)")
    p.add_argument("--x0-m", type=float, default=None,
                   help=f"leading wheelset position at the first sample (m; default "
                        f"{DEFAULT_X0:g}, or from position_m)")
    add_position_args(p)
    add_sensor_args(p)
    p.add_argument("--window-m", default=None,
                   help="LO:HI (m), the stretch to fit; default: all of it that every wheelset "
                        "crosses during the record")
    waves = "{:g}:{:g}".format(*DEFAULT_WAVELENGTH_RANGE)
    p.add_argument("--wavelength-range-m", default=waves,
                   help=f"LO:HI (m), allowed cosine wavelengths (default {waves})")
    p.add_argument("--node-spacing-m", type=float, default=DEFAULT_NODE_SPACING,
                   help="free profile: node spacing (m)")
    p.add_argument("--smoothness-m", type=float, default=DEFAULT_SMOOTHNESS,
                   help=f"free profile: curvature penalty weight (m; default "
                        f"{DEFAULT_SMOOTHNESS:g})")
    p.add_argument("--noise", choices=NOISE_MODELS, default="correlated",
                   help="noise model of the record: correlated (default; the car-body response "
                        "to random track irregularity, from the model and the Chinese HSR PSD, "
                        "plus white sensor noise, both levels estimated from the record; "
                        "several records: one irregularity under every pass), independent "
                        "(several records: each pass its own irregularity, which overstates "
                        "what repeated passes of one line tell) or white (ordinary least "
                        "squares)")
    p.add_argument("--band-hz", default=None,
                   help="LO:HI (Hz): band-pass measured and model before comparing "
                        "(with --noise white)")
    add_smooth_width_arg(p)
    p.add_argument("--start", default=None,
                   help="start here instead of the multi-start grid: A_mm,S_m,C_m per cosine "
                        "(cosine profiles) or one value per node in mm (free)")
    p.add_argument("--align-passes", action="store_true",
                   help="several records: estimate each later pass's chainage offset with the "
                        "settlement (cosine profiles, correlated noise), reported in fit.json "
                        "(passes[].offset_m) with its std, its uncertainty in the settlement's")
    p.add_argument("--bootstrap", type=int, default=0, metavar="RAILS",
                   help="a parametric bootstrap of the correlated-noise fit over RAILS fresh "
                        "rails (>= 8; 64: stds to +-9 %%): fit.json's bootstrap, honest where "
                        "the rail's response near the settlement is not the unsettled "
                        "track's (several passes over one rail)")
    p.add_argument("--method", choices=("lm", "lbfgs"), default="lm",
                   help="least-squares optimiser: lm (default; Levenberg-Marquardt, a few "
                        "steps for a few parameters) or lbfgs (Adam warm-up, then optax's "
                        "L-BFGS; one reverse-mode gradient per step, for many parameters)")
    p.add_argument("--max-iter", type=int, default=DEFAULT_MAX_ITER,
                   help="LM steps or L-BFGS iterations at most")
    p.add_argument("--adam-steps", type=int, default=DEFAULT_ADAM_STEPS,
                   help="Adam warm-up steps (--method lbfgs)")
    add_vehicle_arg(p)
    add_model_args(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_fit)


def scan_args(p):
    from ..inference.scan import DEFAULT_CALIBRATION_KM, DEFAULT_FALSE_ALARM_RATE, SCAN_SLABS

    p.add_argument("record", nargs="+",
                   help="CSV (or Parquet) with time_s, carbody_acc_m_s2 and position_m "
                        "(required here), uniformly sampled, any length; several: repeated "
                        "passes of one line, lined up and each settlement fitted over them all")
    p.add_argument("--profile", default="cosine",
                   help="profile each detection is fitted with: cosine (default), cosines:K or "
                        "free (nodal depths over twice its template's wavelength)")
    p.add_argument("--false-alarm-per-km", type=float, default=DEFAULT_FALSE_ALARM_RATE,
                   help="false detections per km of settlement-free line the threshold allows "
                        f"(default {DEFAULT_FALSE_ALARM_RATE:g})")
    p.add_argument("--calibration-km", type=int, default=DEFAULT_CALIBRATION_KM,
                   help="km of settlement-free records (drawn from the fitted noise model) that "
                        f"set the threshold (default {DEFAULT_CALIBRATION_KM})")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the calibration records")
    add_position_args(p, chainage=True)
    add_sensor_args(p)
    add_smooth_width_arg(p)
    add_vehicle_arg(p)
    add_model_args(p, periods=SCAN_SLABS)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_scan)


# command: (its one-line help, what adds its options)
