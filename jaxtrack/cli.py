"""The ``jaxtrack`` command line. Units at this edge: mm, kN, km/h, named in the output."""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys

import numpy as np

# The library (and with it JAX, ~1 s) is imported inside the functions, for the one command
# that runs: `jaxtrack --help` and an unknown command answer without it.

KMH = 3.6  # km/h per m/s

__all__ = ["main"]


def _enable_x64():
    import jax

    jax.config.update("jax_enable_x64", True)


CACHE_ENV = "JAXTRACK_CACHE_DIR"


def compilation_cache_dir() -> pathlib.Path | None:
    """Where the CLI keeps JAX's persistent compilation cache (None: off).

    ``$JAXTRACK_CACHE_DIR`` if set (an empty value or ``off`` turns the cache
    off), else ``$XDG_CACHE_HOME/jaxtrack/xla``, else ``~/.cache/jaxtrack/xla``.
    The cache only holds compiled programs keyed by their exact computation and
    the JAX/XLA version, so deleting it at any time is safe: the next call
    compiles again.
    """
    import os

    given = os.environ.get(CACHE_ENV)
    if given is not None:
        return None if given.strip().lower() in ("", "off", "0", "none") else pathlib.Path(given)
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "jaxtrack" / "xla"


def _enable_compilation_cache():
    """A second call with the same model loads its compiled programs instead of compiling."""
    import jax

    where = compilation_cache_dir()
    if where is None:
        return
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # a read-only home: run without the cache rather than fail
        print(f"jaxtrack: compilation cache off ({where}: {err.strerror})", file=sys.stderr)
        return
    jax.config.update("jax_compilation_cache_dir", str(where))
    # every program: the model's small ones (static solve, initial state) compile in well
    # under JAX's default 1 s threshold, and together they are much of a call's start-up;
    # a threshold would also make what is stored depend on the machine's load
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


# Memory mappings a command may need: XLA's CPU compiler keeps each compiled program's
# machine code in mappings of its own (~1 000 for a fit's Jacobian program); a scan of a
# 1 km record with three detections peaked at 13 300 at paper resolution (docs/benchmarks.md). A process at
# the kernel's vm.max_map_count dies inside the compiler (SIGSEGV).
MIN_MAP_COUNT = 32768


def _check_map_limit(path="/proc/sys/vm/max_map_count"):
    """Warn, naming the fix, where the host's mapping limit is below what a command may need."""
    try:
        with open(path) as fh:
            limit = int(fh.read())
    except (OSError, ValueError):  # not Linux, or not readable: nothing to say
        return
    if limit < MIN_MAP_COUNT:
        print(f"jaxtrack: warning: vm.max_map_count is {limit}; a long scan or fit may need "
              f"{MIN_MAP_COUNT} memory mappings or more, and a process that reaches the limit "
              "crashes inside XLA's compiler. Raise it: sudo sysctl -w "
              f"vm.max_map_count={4 * MIN_MAP_COUNT}", file=sys.stderr)


def _paper():
    """The defaults of the paper's example, from the library's own."""
    from .settlement import CosineSettlement

    return {f.name: f.default for f in dataclasses.fields(CosineSettlement)}


def _add_settlement_args(p):
    paper = _paper()
    p.add_argument("--amplitude-mm", type=float, default=1e3 * paper["amplitude"],
                   help="settlement amplitude A (mm)")
    p.add_argument("--wavelength-m", type=float, default=paper["wavelength"],
                   help="settlement wavelength s (m)")
    p.add_argument("--centre-m", type=float, default=paper["centre"],
                   help="centre of the settled section (m)")
    p.add_argument("--contact", choices=("exact", "smooth"), default="exact",
                   help="subgrade contact law (default: exact, the paper's step law)")
    _add_smooth_width_arg(p)
    _add_track_arg(p)


def _add_track_arg(p):
    from .track import TRACKS

    p.add_argument("--track", choices=tuple(TRACKS), default="crts1",
                   help="track family (track.TRACKS; default crts1: the paper's CRTS I slab "
                        "track)")


def _track_base(args):
    from .track import track_preset

    return track_preset(args.track)


def _add_smooth_width_arg(p):
    from .contact import DEFAULT_SMOOTH_WIDTH

    p.add_argument("--smooth-width-mm", type=float, default=1e3 * DEFAULT_SMOOTH_WIDTH,
                   help=f"width of the smooth contact law (mm; default "
                        f"{1e3 * DEFAULT_SMOOTH_WIDTH:g} mm)")


def _add_vehicle_arg(p):
    from .vehicle import VEHICLES

    p.add_argument("--vehicle", choices=tuple(VEHICLES), default="crh3",
                   help="vehicle preset: crh3 (default; Table 1 with Cpz and Csz exchanged, "
                        "see docs/validation.md) or crh3-table1 (Table 1's dampers as printed)")


def _add_cars_arg(p):
    p.add_argument("--cars", type=int, default=1,
                   help="a train of this many cars, coupled only through the track, their "
                        "leading wheelsets 24.775 m apart (CRH3 car length); the track and "
                        "the section move and lengthen to fit (default 1)")


def _train(args):
    """The --vehicle preset, or a train of --cars of them."""
    from ._pytree import check_range
    from .vehicle import Train

    check_range("--cars", args.cars, 1)
    return _vehicle(args) if args.cars == 1 else Train.of(args.cars, _vehicle(args))


def _vehicle(args):
    from .vehicle import vehicle_preset

    return vehicle_preset(args.vehicle)


def _static_case(args, vehicle=None):
    """Track, settlement, contact law and the static solve; with a ``vehicle``, the track and
    section are laid out for it (``scenario.layout_for``), else as given."""
    from . import CosineSettlement, solve_static
    from .contact import contact_law
    from .scenario import layout_for

    centre = args.centre_m
    if vehicle is None:
        track = _track_base(args).centred_on(centre)
    else:
        track, _, centre = layout_for(vehicle, args.wavelength_m, centre, base=_track_base(args))
    settlement = CosineSettlement(
        amplitude=args.amplitude_mm * 1e-3, wavelength=args.wavelength_m, centre=centre
    )
    law = contact_law(args.contact, args.smooth_width_mm * 1e-3)
    return track, settlement, law, solve_static(track, settlement, contact=law)


def _cmd_static(args) -> int:
    import numpy as np

    from .plotting import plot_static_deflections, plot_static_forces
    from .summary import static_summary

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    track, settlement, _, result = _static_case(args)
    summary = static_summary(result)
    (out / "static.json").write_text(json.dumps(summary, indent=2) + "\n")
    np.savez(
        out / "static.npz",
        x_rail_m=result.x_rail, z_rail_mm=1e3 * np.asarray(result.z_rail),
        x_slab_m=result.x_slab, z_slab_mm=1e3 * np.asarray(result.z_slab),
        x_base_m=result.x_base, z_base_mm=1e3 * np.asarray(result.z_base),
        settlement_mm=1e3 * np.asarray(result.settlement), gap_mm=1e3 * np.asarray(result.gap),
        contact=result.contact, fastener_force_kN=1e-3 * np.asarray(result.fastener_force),
        mortar_force_kN=1e-3 * np.asarray(result.mortar_force),
        subgrade_force_kN=1e-3 * np.asarray(result.subgrade_force),
    )
    plot_static_deflections(result, out / "fig10_static_deflections.png")
    plot_static_forces(result, out / "fig11_static_forces.png")
    print(f"static settlement {args.amplitude_mm:g} mm / {args.wavelength_m:g} m at "
          f"x = {args.centre_m:g} m, contact {args.contact}")
    for key, value in summary.items():
        print(f"  {key:32s} {value:10.4g}")
    print(f"wrote {out}/static.json, static.npz, fig10_static_deflections.png, "
          "fig11_static_forces.png")
    return _report_results([("static contact iteration", result.result)])


# exit status of a command whose outputs were written but an inner solve did not converge
NOT_CONVERGED = 3


def _report_results(solves) -> int:
    """Print an error for each (what, RESULTS code) that is not successful; the exit status."""
    from .fixed_point import RESULTS, describe_result

    failed = [(what, int(np.max(code))) for what, code in solves
              if int(np.max(code)) != RESULTS.successful]
    for what, code in failed:
        print(f"jaxtrack: error: {what}: {describe_result(code)} (outputs written anyway)",
              file=sys.stderr)
    return NOT_CONVERGED if failed else 0


def _cmd_run(args) -> int:
    import jax
    import numpy as np

    from . import Scenario, sample_irregularity, simulate
    from .plotting import (
        plot_force_maps,
        plot_rail_snapshots,
        plot_static_deflections,
        plot_static_forces,
        plot_vehicle_response,
    )
    from .scenario import layout_for
    from .summary import (
        DYNAMIC_KEYS,
        car_summaries,
        dynamic_summary,
        leading_wheel_summary,
        static_summary,
    )

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    vehicle = _train(args)
    track, settlement, law, static = _static_case(args, vehicle)
    _, x0, _ = layout_for(vehicle, args.wavelength_m, args.centre_m, base=_track_base(args))
    summary = {"static": static_summary(static), "dynamic": {}}
    irregularity = None
    if args.irregularity == "chinese-hsr":
        irregularity = sample_irregularity(jax.random.PRNGKey(args.seed), track.x_start, track.x_end)
    speed = args.speed_kmh / KMH
    summary["vehicle"] = args.vehicle
    summary["cars"] = args.cars
    results, leading = {}, {}
    scenario = Scenario(track, vehicle, settlement, speed=speed, contact=law,
                        irregularity=irregularity, x0=x0)
    # one pytree structure for both: the second run reuses the first one's trace and program
    for case, run in zip(("contact_failure", "perfect_contact"), scenario.with_perfect_contact()):
        r = simulate(run)
        results[case] = r
        summary["dynamic"][case] = dynamic_summary(r, ride=irregularity is not None)
        if args.cars > 1:
            summary["dynamic"][case]["cars"] = car_summaries(r)
        leading[case] = leading_wheel_summary(r)
        np.savez(
            out / f"dynamic_{case}.npz",
            t_s=r.t, wheel_x_m=r.wheel_x, wheel_force_kN=1e-3 * np.asarray(r.wheel_force),
            carbody_acc_m_s2=r.carbody_acc, carbody_pitch_acc_rad_s2=r.carbody_pitch_acc,
            carbody_acc_bogie_m_s2=r.carbody_acc_bogie,
            bogie_acc_m_s2=r.bogie_acc, rail_under_wheel_mm=1e3 * np.asarray(r.rail_under_wheel),
            field_t_s=r.field_t, x_rail_m=r.x_rail, rail_field_mm=1e3 * np.asarray(r.rail_field),
            fastener_field_kN=1e-3 * np.asarray(r.fastener_field), x_base_m=r.x_base,
            subgrade_field_kN=1e-3 * np.asarray(r.subgrade_field),
        )
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    # what the paper reads off its Figs. 12(a) and 13, for the docs' comparison (docs/validation.md)
    (out / "leading_wheel.json").write_text(json.dumps(leading, indent=2) + "\n")
    lo, hi = (float(v) for v in settlement.section)
    window = (lo - 15.0, hi + 15.0)
    plot_static_deflections(static, out / "fig10_static_deflections.png")
    plot_static_forces(static, out / "fig11_static_forces.png")
    plot_vehicle_response(results["contact_failure"], results["perfect_contact"],
                          out / "fig12_vehicle_response.png")
    plot_rail_snapshots(results["contact_failure"], (0.30, 0.39, 0.45, 0.57, 0.75), window,
                        out / "fig13_rail_displacement.png")
    plot_force_maps(results["contact_failure"], window, out / "fig14_force_maps.png")

    cars = f" x {args.cars} cars (x0 = {x0:g} m, {track.length:g} m track)" if args.cars > 1 else ""
    print(f"settlement {args.amplitude_mm:g} mm / {args.wavelength_m:g} m at x = "
          f"{float(settlement.centre):g} m, {args.speed_kmh:g} km/h, vehicle {args.vehicle}"
          f"{cars}, contact {args.contact}, irregularity {args.irregularity}")
    print(f"  {'quantity':32s} {'contact failure':>16s} {'perfect contact':>16s}")
    fail, perf = summary["dynamic"]["contact_failure"], summary["dynamic"]["perfect_contact"]
    for key in DYNAMIC_KEYS:
        print(f"  {key:32s} {fail[key]:16.4g} {perf[key]:16.4g}")
    for car in fail.get("cars", []):
        print(f"  car {car['car']}: max wheel force {car['max_wheel_force_kN']:.4g} kN, max "
              f"car-body acc. {car['max_carbody_acc_m_s2']:.3g} m/s^2 (centre), "
              f"{car['max_carbody_acc_bogie_m_s2']:.3g} (over the bogies), contact failure")
    for key in leading["contact_failure"]:
        print(f"  {'leading wheel ' + key:32s} {leading['contact_failure'][key]:16.4g} "
              f"{leading['perfect_contact'][key]:16.4g}")
    print(f"wrote {out}/summary.json, leading_wheel.json, dynamic_contact_failure.npz, "
          "dynamic_perfect_contact.npz, fig10-fig14 PNGs")
    return _report_results([("static contact iteration", static.result)]
                           + [(f"{case}: initial state's contact iteration", r.result)
                              for case, r in results.items()])


def parse_grid(spec: str, option: str):
    """``start:stop:count`` (evenly spaced, inclusive) or ``a,b,c``, as floats."""
    try:
        if ":" in spec:
            parts = spec.split(":")
            if len(parts) != 3:
                raise ValueError
            start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
            if count < 1 or (count == 1 and start != stop) or stop < start:
                raise ValueError
            values = [start] if count == 1 else list(np.linspace(start, stop, count))
        else:
            values = [float(v) for v in spec.split(",")]
    except ValueError:
        raise ValueError(
            f"{option} must be START:STOP:COUNT (STOP >= START, COUNT >= 1 whole) or a comma "
            f"list of numbers; got {spec!r}"
        ) from None
    if not all(np.isfinite(values)):
        raise ValueError(f"{option} must be finite numbers; got {spec!r}")
    return np.asarray(values)


def _cmd_sweep(args) -> int:
    import csv

    from .plotting import plot_limit_curves, plot_sweep_metric
    from .sweep import ACC_LIMIT_METRIC, DEFAULT_LIMITS, SWEEP_METRICS, settlement_limits, sweep

    amplitudes = 1e-3 * parse_grid(args.amplitude_mm, "--amplitude-mm")
    wavelengths = parse_grid(args.wavelength_m, "--wavelength-m")
    speeds = parse_grid(args.speed_kmh, "--speed-kmh") / KMH
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = sweep(amplitudes, wavelengths, speeds, centre=args.centre_m,
                   vehicle=_train(args), chunk_size=args.chunk_size,
                   base_track=_track_base(args))
    limits = dict(DEFAULT_LIMITS)
    if args.max_carbody_acc is not None:
        limits[ACC_LIMIT_METRIC] = args.max_carbody_acc
    if args.max_unloading_rate is not None:
        limits["max_unloading_rate"] = args.max_unloading_rate
    amp, status = settlement_limits(result, limits)

    # edges: mm, kN, km/h, named in every column
    columns = {
        "speed_kmh": lambda r: KMH * r["speed"], "wavelength_m": lambda r: r["wavelength"],
        "amplitude_mm": lambda r: 1e3 * r["amplitude"],
    }
    convert = {"N": ("kN", 1e-3), "m": ("mm", 1e3), "m/s^2": ("m_s2", 1.0), "1": ("", 1.0)}
    for name, unit in SWEEP_METRICS.items():
        suffix, factor = convert[unit]
        if name == "static_unsupported_length":
            suffix, factor = "m", 1.0
        key = f"{name}_{suffix}" if suffix else name
        columns[key] = lambda r, n=name, f=factor: f * r[n]
    with open(out / "sweep.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for row in result.rows():
            w.writerow([f"{fn(row):.6g}" for fn in columns.values()])
    np.savez(out / "sweep.npz", amplitude_m=result.amplitudes, wavelength_m=result.wavelengths,
             speed_m_s=result.speeds, limit_amplitude_m=amp, limit_status=status,
             duration_s=result.duration, **{f"{k}_SI": v for k, v in result.metrics.items()})
    for name in SWEEP_METRICS:
        if name != "result":
            plot_sweep_metric(result, name, out / f"sweep_{name}.png")
    plot_limit_curves(result, amp, status, limits, out / "sweep_limits.png")
    print(f"{amplitudes.size * wavelengths.size * speeds.size} cases in {result.seconds:.1f} s; "
          f"limits: " + ", ".join(f"{k} <= {v:g}" for k, v in limits.items()))
    print(f"  {'speed km/h':>10s} {'wavelength m':>13s} {'limit amplitude mm':>20s}")
    for i, v in enumerate(speeds):
        for j, s in enumerate(wavelengths):
            note = {0: "", 1: " (no limit reached: >=)", -1: " (smallest amplitude fails: <=)"}
            print(f"  {KMH * v:10.4g} {s:13.4g} {1e3 * amp[i, j]:20.4g}{note[int(status[i, j])]}")
    print(f"wrote {out}/sweep.csv, sweep.npz, sweep_*.png")
    codes = result.metrics["result"]
    bad = [f"{1e3 * r['amplitude']:g} mm / {r['wavelength']:g} m / {KMH * r['speed']:g} km/h"
           for r in result.rows() if r["result"] != 0]
    return _report_results([(f"inner solves of {len(bad)} case(s) ({'; '.join(bad[:5])}"
                             f"{' ...' if len(bad) > 5 else ''})", codes)] if bad else [])


def _add_model_args(p, slabs=None):
    from .resolution import RESOLUTIONS
    from .track import Track

    p.add_argument("--resolution", choices=tuple(RESOLUTIONS), default="paper",
                   help="model resolution: paper (dt 1e-4 s, rail modes to 1.25 m) or coarse "
                        "(dt 2e-4 s, rail modes to 2.5 m; ~2%% off in car-body acceleration, "
                        "2.5x faster)")
    default = Track() if slabs is None else Track(n_slabs=slabs)
    _add_track_arg(p)
    p.add_argument("--track-slabs", type=int, default=default.n_slabs,
                   help=f"track length in slabs of {default.slab_period:g} m, from x = "
                        f"{default.x_start:g} m (default {default.n_slabs}: {default.length:g} m)")
    p.add_argument("--slab-joint-m", type=float, default=None,
                   help="a slab joint's position in the record's coordinates (m): the model's "
                        f"slabs are laid from it (default: joints at {default.x_start:g} + "
                        f"{default.slab_period:g} k m, a slab centred at 70 m)")
    p.add_argument("--sensor-offset-m", type=float, default=0.0,
                   help="accelerometer position ahead of the car-body centre (m; default 0, "
                        "the centre; +8.75 is above the front bogie)")


def _model(args):
    from .resolution import model_resolution

    track = _track_base(args).with_periods(args.track_slabs)
    if args.slab_joint_m is not None:
        track = track.with_joint_at(args.slab_joint_m)
    modes, dt = model_resolution(track, args.resolution)
    return track, modes, dt


def _floats(spec, option):
    try:
        values = [float(v) for v in str(spec).split(",")]
    except ValueError:
        raise ValueError(f"{option} must be a number or a comma list of numbers; got {spec!r}"
                         ) from None
    return values


def _cmd_synth(args) -> int:
    import jax

    from . import CosineSettlement, SettlementSum
    from .contact import contact_law
    from .record import write_record

    amps = _floats(args.amplitude_mm, "--amplitude-mm")
    waves = _floats(args.wavelength_m, "--wavelength-m")
    centres = _floats(args.centre_m, "--centre-m")
    if not len(amps) == len(waves) == len(centres):
        raise ValueError("--amplitude-mm, --wavelength-m and --centre-m must list the same "
                         f"number of cosines; got {len(amps)}, {len(waves)} and {len(centres)}")
    parts = tuple(CosineSettlement(1e-3 * a, w, c) for a, w, c in zip(amps, waves, centres))
    settlement = parts[0] if len(parts) == 1 else SettlementSum(parts)
    track, modes, dt = _model(args)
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
    import dataclasses

    from .dynamics import DEFAULT_SPEED, DEFAULT_X0
    from .line import synthesize_line
    from .record import read_trajectory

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
        settlement, **motion, key=key_noise, rate=args.rate_hz, noise=args.noise, track=track, vehicle=_vehicle(args),
        modes=modes, dt=dt, contact=contact, sensor_offset=args.sensor_offset_m,
        irregularity_key=key_irr if args.irregularity == "chinese-hsr" else None)
    return dataclasses.replace(record, position=None) if args.no_position else record


def _synth_section(args, settlement, track, modes, dt, contact, key_irr, key_noise):
    from . import sample_irregularity
    from .inference.experiment import synthesize

    irregularity = None
    if args.irregularity == "chinese-hsr":
        irregularity = sample_irregularity(key_irr, track.x_start, track.x_end)
    return synthesize(settlement, speed=args.speed_kmh / KMH, key=key_noise, x0=args.x0_m,
                      duration=args.duration_s, rate=args.rate_hz, noise=args.noise,
                      irregularity=irregularity, track=track, vehicle=_vehicle(args),
                      modes=modes, dt=dt, contact=contact,
                      sensor_offset=args.sensor_offset_m, with_position=not args.no_position,
                      acceleration=-args.braking_m_s2)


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
    from .contact import SmoothContact
    from .dynamics import DEFAULT_SPEED, DEFAULT_X0
    from .inference.experiment import Experiment
    from .inference.fitting import fit
    from .inference.profiles import CosineProfile, FreeProfile
    from .record import read_record
    from .summary import write_fit

    kind, count = _parse_profile(args.profile)
    track, modes, dt = _model(args)
    band = None if args.band_hz is None else _range(args.band_hz, "--band-hz")
    if band is not None and args.noise != "white":
        raise ValueError("--band-hz needs --noise white: the correlated noise model whitens "
                         "the full record")
    check_width = args.smooth_width_mm
    if not check_width > 0:
        raise ValueError(f"--smooth-width-mm must lie in (0, inf) mm; got {check_width:g}")
    passes = []
    for path in args.record:  # several records: passes over the same section, one settlement
        record = read_record(path)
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
            record, speed=speed, x0=x0, track=track, vehicle=_vehicle(args), modes=modes, dt=dt,
            contact=SmoothContact(1e-3 * args.smooth_width_mm),
            sensor_offset=args.sensor_offset_m, band=band))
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
              f"{_speeds(e)}, x0 = {e.x0:.4g} m")
    print(f"fitting {args.profile} over [{window[0]:.4g}, {window[1]:.4g}] m "
          f"({profile.n_params} parameters) to {len(passes)} record(s), noise {args.noise}")
    start = None
    if args.start is not None:
        start = np.asarray(_floats(args.start, "--start"))
        # mm, m, m per cosine, or mm per node; a wrong count is fit()'s error to give
        scale = np.array([1e-3, 1.0, 1.0]) if kind == "cosine" else np.array([1e-3])
        if start.size % scale.size == 0:
            start = start * np.tile(scale, start.size // scale.size)
    exp = passes[0] if len(passes) == 1 else passes
    # one cosine under correlated noise: the GLS objective can have a second basin that the
    # least-squares optimum lies in (profiles.BASIN_SCALES)
    basins = ({"gls_starts": profile.basin_starts}
              if kind == "cosine" and count == 1 and args.noise == "correlated" else {})
    result = fit(exp, profile, noise=args.noise, start=start, method=args.method,
                 max_iter=args.max_iter, adam_steps=args.adam_steps, **basins)

    summary = write_fit(args.out, result, exp, resolution=args.resolution, vehicle=args.vehicle)
    for key in ("amplitude_mm", "wavelength_m", "centre_m"):
        vals, stds = np.atleast_1d(summary[key]), np.atleast_1d(summary[key + "_std"])
        shown = ", ".join(f"{v:.6g}" + ("" if s is None else f" ± {s:.2g}")
                          for v, s in zip(vals, stds))
        print(f"  {key:14s} {shown}  (± 1 std: {summary['uncertainty']['short']})")
    extra = " profile.csv," if kind == "free" else ""
    print(f"wrote {args.out}/fit.json,{extra} fit_acceleration.png, fit_profile.png")
    if not result.converged:
        print(f"jaxtrack: error: the fit did not converge ({result.reason}); raise --max-iter "
              "or start elsewhere (outputs written anyway)", file=sys.stderr)
        return NOT_CONVERGED
    return 0


def _cmd_scan(args) -> int:
    import jax

    from .contact import SmoothContact
    from .inference.scan import scan
    from .record import read_record
    from .summary import write_scan

    track, modes, dt = _model(args)
    record = read_record(args.record)
    print(f"{record.source}: {record.n} samples over {record.elapsed[-1]:.3f} s"
          + ("" if record.position is None else
             f", {record.position[0]:.6g} to {record.position[-1]:.6g} m"))
    result = scan(record, vehicle=_vehicle(args), track=track, modes=modes, dt=dt,
                  contact=SmoothContact(1e-3 * args.smooth_width_mm),
                  sensor_offset=args.sensor_offset_m,
                  false_alarm_rate=args.false_alarm_per_km, calibration_km=args.calibration_km,
                  profile=args.profile, key=jax.random.PRNGKey(args.seed))
    write_scan(args.out, result, record, resolution=args.resolution, vehicle=args.vehicle)
    km = result.info["length_km"]
    seconds = result.info["seconds"]["total"]
    print(f"{len(result.detections)} settlement(s) over {km:.3g} km (threshold: likelihood "
          f"ratio {result.threshold:.4g}, {result.false_alarm_rate:g} false alarms per km); "
          f"{seconds:.0f} s, {km / seconds * 60.0:.3g} km per minute")
    for row in result.detections:
        sd = {c: "" if row.get(c) is None else f" +- {row[c]:.2g}"
              for c in ("centre_m_std", "amplitude_mm_std", "wavelength_m_std")}
        print(f"  {row['centre_m']:10.2f} m{sd['centre_m_std']}: {row['amplitude_mm']:.3g} mm"
              f"{sd['amplitude_mm_std']}, {row['wavelength_m']:.3g} m{sd['wavelength_m_std']}; "
              f"LR {row['statistic']:.4g}, false-alarm probability "
              f"{row['false_alarm_probability']:.3g}")
    print(f"wrote {args.out}/settlements.csv, scan.json, scan.png")
    return 0


def _static_args(p):
    _add_settlement_args(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_static)


def _run_args(p):
    from .dynamics import DEFAULT_SPEED

    _add_settlement_args(p)
    p.add_argument("--speed-kmh", type=float, default=KMH * DEFAULT_SPEED, help="train speed (km/h)")
    p.add_argument("--irregularity", choices=("none", "chinese-hsr"), default="none",
                   help="random vertical irregularity (Chinese high-speed PSD); default none")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the irregularity sample")
    _add_vehicle_arg(p)
    _add_cars_arg(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_run)


def _sweep_args(p):
    from .dynamics import DEFAULT_SPEED

    paper = _paper()
    p.add_argument("--amplitude-mm", default="5:30:6", help="START:STOP:COUNT or a,b,c (mm)")
    p.add_argument("--wavelength-m", default="5:40:8", help="START:STOP:COUNT or a,b,c (m)")
    p.add_argument("--speed-kmh", default=f"{KMH * DEFAULT_SPEED:g}",
                   help="START:STOP:COUNT or a,b,c (km/h)")
    p.add_argument("--centre-m", type=float, default=paper["centre"],
                   help="centre of the section (m)")
    p.add_argument("--chunk-size", type=int, default=None, help="cases per vmap batch")
    p.add_argument("--max-carbody-acc", type=float, default=None,
                   help="limit on car-body acceleration on the floor over the bogies, "
                        "unfiltered (m/s^2; default 1.3)")
    p.add_argument("--max-unloading-rate", type=float, default=None,
                   help="limit on wheel unloading rate (default 0.6)")
    _add_vehicle_arg(p)
    _add_cars_arg(p)
    _add_track_arg(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_sweep)


def _synth_args(p):
    from .dynamics import DEFAULT_SPEED, DEFAULT_X0
    from .inference.experiment import DEFAULT_RATE

    paper = _paper()
    p.add_argument("--amplitude-mm", default=f"{1e3 * paper['amplitude']:g}",
                   help="settlement amplitude (mm); a comma list gives a sum of cosines")
    p.add_argument("--wavelength-m", default=f"{paper['wavelength']:g}",
                   help="settlement wavelength (m), or a list")
    p.add_argument("--centre-m", default=f"{paper['centre']:g}",
                   help="centre of the section (m), or a list")
    p.add_argument("--contact", choices=("exact", "smooth"), default="exact",
                   help="subgrade contact law of the model that makes the record (default exact)")
    _add_smooth_width_arg(p)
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
                        "anywhere on it: one continuous run on a track segment (--track-slabs) "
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
    _add_vehicle_arg(p)
    _add_model_args(p)
    p.add_argument("--out", required=True, help="output CSV")
    p.set_defaults(func=_cmd_synth)


def _fit_args(p):
    from .dynamics import DEFAULT_SPEED, DEFAULT_X0
    from .inference.fitting import DEFAULT_ADAM_STEPS, DEFAULT_MAX_ITER, NOISE_MODELS
    from .inference.profiles import (
        DEFAULT_NODE_SPACING,
        DEFAULT_SMOOTHNESS,
        DEFAULT_WAVELENGTH_RANGE,
    )

    p.add_argument("record", nargs="+",
                   help="CSV with time_s, carbody_acc_m_s2 [, position_m]; several: passes over "
                        "the same section (each its own kinematics and noise levels), fitted "
                        "with one settlement")
    p.add_argument("--profile", default="cosine", help="cosine, cosines:K or free")
    p.add_argument("--speed-kmh", type=float, default=None,
                   help=f"train speed (km/h; default {KMH * DEFAULT_SPEED:g}, or from "
                        "position_m when present)")
    p.add_argument("--x0-m", type=float, default=None,
                   help=f"leading wheelset position at the first sample (m; default "
                        f"{DEFAULT_X0:g}, or from position_m)")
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
                        "plus white sensor noise, both levels estimated from the record) or "
                        "white (ordinary least squares)")
    p.add_argument("--band-hz", default=None,
                   help="LO:HI (Hz): band-pass measured and model before comparing "
                        "(with --noise white)")
    _add_smooth_width_arg(p)
    p.add_argument("--start", default=None,
                   help="start here instead of the multi-start grid: A_mm,S_m,C_m per cosine "
                        "(cosine profiles) or one value per node in mm (free)")
    p.add_argument("--method", choices=("lm", "lbfgs"), default="lm",
                   help="least-squares optimiser: lm (default; Levenberg-Marquardt, a few "
                        "steps for a few parameters) or lbfgs (Adam warm-up, then optax's "
                        "L-BFGS; one reverse-mode gradient per step, for many parameters)")
    p.add_argument("--max-iter", type=int, default=DEFAULT_MAX_ITER,
                   help="LM steps or L-BFGS iterations at most")
    p.add_argument("--adam-steps", type=int, default=DEFAULT_ADAM_STEPS,
                   help="Adam warm-up steps (--method lbfgs)")
    _add_vehicle_arg(p)
    _add_model_args(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_fit)


def _scan_args(p):
    from .inference.scan import DEFAULT_CALIBRATION_KM, DEFAULT_FALSE_ALARM_RATE, SCAN_SLABS

    p.add_argument("record", help="CSV with time_s, carbody_acc_m_s2 and position_m (required "
                                  "here), uniformly sampled, any length")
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
    _add_smooth_width_arg(p)
    _add_vehicle_arg(p)
    _add_model_args(p, slabs=SCAN_SLABS)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_scan)


# command: (its one-line help, what adds its options)
_COMMANDS = {
    "static": ("stage 1: the track settled under its own weight", _static_args),
    "run": ("the paper's example: static stage, then both dynamic cases", _run_args),
    "sweep": ("grid of runs over amplitude x wavelength (x speed)", _sweep_args),
    "synth": ("a synthetic car-body acceleration record (twin experiments)", _synth_args),
    "fit": ("fit a settlement profile to a measured acceleration record", _fit_args),
    "scan": ("find and size every settlement in a long record", _scan_args),
}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="jaxtrack", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (summary, add_options) in _COMMANDS.items():
        p = sub.add_parser(name, help=summary)
        if argv and argv[0] == name:  # only the command that runs imports the library
            add_options(p)
    args = parser.parse_args(argv)
    _check_map_limit()
    _enable_x64()
    _enable_compilation_cache()
    try:
        return args.func(args)
    except (ValueError, FloatingPointError) as err:
        print(f"jaxtrack: error: {err}", file=sys.stderr)
        return 2




if __name__ == "__main__":
    sys.exit(main())
