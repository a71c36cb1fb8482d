"""The ``jaxtrack`` command line. Units at this edge: mm, kN, km/h, named in the output."""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

import numpy as np

__all__ = ["main"]


def _enable_x64():
    import jax

    jax.config.update("jax_enable_x64", True)


def _add_settlement_args(p):
    p.add_argument("--amplitude-mm", type=float, default=10.0, help="settlement amplitude A (mm)")
    p.add_argument("--wavelength-m", type=float, default=10.0, help="settlement wavelength s (m)")
    p.add_argument("--centre-m", type=float, default=70.0, help="centre of the settled section (m)")
    p.add_argument("--contact", choices=("exact", "smooth"), default="exact",
                   help="subgrade contact law (default: exact, the paper's step law)")
    p.add_argument("--smooth-width-mm", type=float, default=1e-3,
                   help="width of the smooth contact law (mm; default 0.001 mm = 1 um)")


def _add_vehicle_arg(p):
    from .vehicle import VEHICLES

    p.add_argument("--vehicle", choices=tuple(VEHICLES), default="crh3",
                   help="vehicle preset: crh3 (default; Table 1 with Cpz and Csz exchanged, "
                        "see the README) or crh3-table1 (Table 1's dampers as printed)")


def _vehicle(args):
    from .vehicle import vehicle_preset

    return vehicle_preset(args.vehicle)


def _static_case(args):
    from . import CosineSettlement, Track, solve_static
    from .contact import contact_law

    track = Track().centred_on(args.centre_m)
    settlement = CosineSettlement(
        amplitude=args.amplitude_mm * 1e-3, wavelength=args.wavelength_m, centre=args.centre_m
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
    if not bool(result.converged):
        why = "cycled between two contact sets" if bool(result.cycling) else "hit max_iter"
        print(f"warning: static contact iteration did not converge ({why})", file=sys.stderr)
    summary = static_summary(result, track, settlement)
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
    plot_static_deflections(result, track, settlement, out / "fig10_static_deflections.png")
    plot_static_forces(result, track, settlement, out / "fig11_static_forces.png")
    print(f"static settlement {args.amplitude_mm:g} mm / {args.wavelength_m:g} m at "
          f"x = {args.centre_m:g} m, contact {args.contact}")
    for key, value in summary.items():
        print(f"  {key:32s} {value:10.4g}")
    print(f"wrote {out}/static.json, static.npz, fig10_static_deflections.png, "
          "fig11_static_forces.png")
    return 0


def _cmd_run(args) -> int:
    import jax
    import numpy as np

    from . import sample_irregularity, simulate
    from .plotting import (
        plot_force_maps,
        plot_rail_snapshots,
        plot_static_deflections,
        plot_static_forces,
        plot_vehicle_response,
    )
    from .summary import dynamic_summary, leading_wheel_summary, static_summary

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    track, settlement, law, static = _static_case(args)
    summary = {"static": static_summary(static, track, settlement), "dynamic": {}}
    irregularity = None
    if args.irregularity == "chinese-hsr":
        irregularity = sample_irregularity(jax.random.PRNGKey(args.seed), track.x_start, track.x_end)
    speed = args.speed_kmh / 3.6
    vehicle = _vehicle(args)
    summary["vehicle"] = args.vehicle
    results, leading = {}, {}
    for case, perfect in (("contact_failure", False), ("perfect_contact", True)):
        r = simulate(track, vehicle, settlement, speed=speed, contact=law,
                     perfect_contact=perfect, irregularity=irregularity)
        results[case] = r
        summary["dynamic"][case] = dynamic_summary(r, ride=irregularity is not None)
        leading[case] = leading_wheel_summary(r, settlement.section)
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
    # what the paper reads off its Figs. 12(a) and 13, for the README's comparison
    (out / "leading_wheel.json").write_text(json.dumps(leading, indent=2) + "\n")
    lo, hi = (float(v) for v in settlement.section)
    window = (lo - 15.0, hi + 15.0)
    plot_static_deflections(static, track, settlement, out / "fig10_static_deflections.png")
    plot_static_forces(static, track, settlement, out / "fig11_static_forces.png")
    plot_vehicle_response(results["contact_failure"], results["perfect_contact"],
                          out / "fig12_vehicle_response.png")
    plot_rail_snapshots(results["contact_failure"], (0.30, 0.39, 0.45, 0.57, 0.75), window,
                        out / "fig13_rail_displacement.png")
    plot_force_maps(results["contact_failure"], window, out / "fig14_force_maps.png")

    print(f"settlement {args.amplitude_mm:g} mm / {args.wavelength_m:g} m at x = "
          f"{args.centre_m:g} m, {args.speed_kmh:g} km/h, vehicle {args.vehicle}, contact "
          f"{args.contact}, irregularity {args.irregularity}")
    print(f"  {'quantity':32s} {'contact failure':>16s} {'perfect contact':>16s}")
    fail, perf = summary["dynamic"]["contact_failure"], summary["dynamic"]["perfect_contact"]
    for key in fail:
        print(f"  {key:32s} {fail[key]:16.4g} {perf[key]:16.4g}")
    for key in leading["contact_failure"]:
        print(f"  {'leading wheel ' + key:32s} {leading['contact_failure'][key]:16.4g} "
              f"{leading['perfect_contact'][key]:16.4g}")
    print(f"wrote {out}/summary.json, leading_wheel.json, dynamic_contact_failure.npz, "
          "dynamic_perfect_contact.npz, fig10-fig14 PNGs")
    return 0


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
    speeds = parse_grid(args.speed_kmh, "--speed-kmh") / 3.6
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = sweep(amplitudes, wavelengths, speeds, centre=args.centre_m,
                   vehicle=_vehicle(args), chunk_size=args.chunk_size)
    limits = dict(DEFAULT_LIMITS)
    if args.max_carbody_acc is not None:
        limits[ACC_LIMIT_METRIC] = args.max_carbody_acc
    if args.max_unloading_rate is not None:
        limits["max_unloading_rate"] = args.max_unloading_rate
    amp, status = settlement_limits(result, limits)

    # edges: mm, kN, km/h, named in every column
    columns = {
        "speed_kmh": lambda r: 3.6 * r["speed"], "wavelength_m": lambda r: r["wavelength"],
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
        plot_sweep_metric(result, name, out / f"sweep_{name}.png")
    plot_limit_curves(result, amp, status, limits, out / "sweep_limits.png")
    print(f"{amplitudes.size * wavelengths.size * speeds.size} cases in {result.seconds:.1f} s; "
          f"limits: " + ", ".join(f"{k} <= {v:g}" for k, v in limits.items()))
    print(f"  {'speed km/h':>10s} {'wavelength m':>13s} {'limit amplitude mm':>20s}")
    for i, v in enumerate(speeds):
        for j, s in enumerate(wavelengths):
            note = {0: "", 1: " (no limit reached: >=)", -1: " (smallest amplitude fails: <=)"}
            print(f"  {3.6 * v:10.4g} {s:13.4g} {1e3 * amp[i, j]:20.4g}{note[int(status[i, j])]}")
    print(f"wrote {out}/sweep.csv, sweep.npz, sweep_*.png")
    return 0


# model resolution presets: (time step s, shortest rail and base modal wavelengths m)
RESOLUTIONS = {
    "paper": (1.0e-4, 1.25, 2.5),
    # twice the step and half the modes: car-body acceleration within ~2 % of
    # "paper" (measured on a 10 mm / 10 m settlement), about 10x faster
    "coarse": (2.0e-4, 2.5, 5.0),
}


def _add_model_args(p):
    p.add_argument("--resolution", choices=tuple(RESOLUTIONS), default="paper",
                   help="model resolution: paper (dt 1e-4 s, rail modes to 1.25 m) or coarse "
                        "(dt 2e-4 s, rail modes to 2.5 m; ~2%% off in car-body acceleration, "
                        "~10x faster)")
    p.add_argument("--track-slabs", type=int, default=30,
                   help="track length in slabs of 5 m, from x = 2.5 m (default 30: 150 m)")
    p.add_argument("--sensor-offset-m", type=float, default=0.0,
                   help="accelerometer position ahead of the car-body centre (m; default 0, "
                        "the centre; +8.75 is above the front bogie)")


def _model(args):
    from . import ModeCounts, Track

    dt, rail_wl, base_wl = RESOLUTIONS[args.resolution]
    track = Track(n_slabs=args.track_slabs)
    modes = ModeCounts.for_track(track, rail_wavelength=rail_wl, base_wavelength=base_wl)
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

    from . import CosineSettlement, SettlementSum, sample_irregularity
    from .contact import contact_law
    from .inverse import synthesize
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
    irregularity = None
    if args.irregularity == "chinese-hsr":
        irregularity = sample_irregularity(key_irr, track.x_start, track.x_end)
    record = synthesize(settlement, speed=args.speed_kmh / 3.6, key=key_noise, x0=args.x0_m,
                        duration=args.duration_s, rate=args.rate_hz, noise=args.noise,
                        irregularity=irregularity, track=track, vehicle=_vehicle(args),
                        modes=modes, dt=dt, contact=contact_law(args.contact, args.smooth_width_mm * 1e-3),
                        sensor_offset=args.sensor_offset_m, with_position=not args.no_position)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_record(out, record)
    print(f"synthetic record: {len(parts)} cosine(s), {args.speed_kmh:g} km/h, noise "
          f"{args.noise:g} x RMS, irregularity {args.irregularity}, {record.n} samples at "
          f"{args.rate_hz:g} Hz over {record.elapsed[-1]:.3f} s; peak |acc| "
          f"{np.abs(record.acc).max():.4g} m/s^2")
    print(f"wrote {out}")
    return 0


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


def _cmd_fit(args) -> int:
    from .contact import SmoothContact
    from .inverse import Experiment, fit
    from .profiles import CosineProfile, FreeProfile
    from .record import read_record

    kind, count = _parse_profile(args.profile)
    record = read_record(args.record)
    track, modes, dt = _model(args)
    speed = None if args.speed_kmh is None else args.speed_kmh / 3.6
    x0 = args.x0_m
    if record.position is None:
        assumed = []
        if speed is None:
            speed = 300.0 / 3.6
            assumed.append("300 km/h (--speed-kmh)")
        if x0 is None:
            x0 = 32.5
            assumed.append("x0 = 32.5 m (--x0-m)")
        if assumed:
            # the fitted wavelength and centre scale with these: say so
            print(f"note: {record.source} has no position_m column; assuming "
                  f"{' and '.join(assumed)}")
    band = None if args.band_hz is None else _range(args.band_hz, "--band-hz")
    check_width = args.smooth_width_mm
    if not check_width > 0:
        raise ValueError(f"--smooth-width-mm must lie in (0, inf) mm; got {check_width:g}")
    exp = Experiment.from_record(record, speed=speed, x0=x0, track=track,
                                 vehicle=_vehicle(args), modes=modes, dt=dt,
                                 contact=SmoothContact(1e-3 * args.smooth_width_mm),
                                 sensor_offset=args.sensor_offset_m, band=band)
    window = exp.coverage if args.window_m is None else _range(args.window_m, "--window-m")
    waves = _range(args.wavelength_range_m, "--wavelength-range-m")
    shortest = 2.0 * args.node_spacing_m if kind == "free" else waves[0]
    exp.check_window(window, shortest)  # before the profile: its own checks say less
    if kind == "free":
        profile = FreeProfile(window, spacing=args.node_spacing_m, smoothness=args.smoothness_m)
    else:
        profile = CosineProfile(window, count=count, wavelength_range=waves)
    print(f"{record.source}: {record.n} samples over {record.elapsed[-1]:.3f} s, "
          f"{3.6 * exp.speed:.4g} km/h, x0 = {exp.x0:.4g} m; fitting {args.profile} over "
          f"[{window[0]:.4g}, {window[1]:.4g}] m ({profile.n_params} parameters)")
    start = None
    if args.start is not None:
        start = np.asarray(_floats(args.start, "--start"))
        # mm, m, m per cosine, or mm per node; a wrong count is fit()'s error to give
        scale = np.array([1e-3, 1.0, 1.0]) if kind == "cosine" else np.array([1e-3])
        if start.size % scale.size == 0:
            start = start * np.tile(scale, start.size // scale.size)
    result = fit(exp, profile, start=start, max_iter=args.max_iter, adam_steps=args.adam_steps)

    summary = write_fit(args.out, result, exp, profile=args.profile,
                        resolution=args.resolution, vehicle=args.vehicle)
    for key in ("amplitude_mm", "wavelength_m", "centre_m"):
        vals, stds = np.atleast_1d(summary[key]), np.atleast_1d(summary[key + "_std"])
        shown = ", ".join(f"{v:.6g}" + ("" if s is None else f" ± {s:.2g}")
                          for v, s in zip(vals, stds))
        print(f"  {key:14s} {shown}  (± 1 std, noise only)")
    extra = " profile.csv," if kind == "free" else ""
    print(f"wrote {args.out}/fit.json,{extra} fit_acceleration.png, fit_profile.png")
    return 0


def write_fit(out, result, exp, *, profile, resolution, vehicle="crh3"):
    """fit.json (mm and m at this edge), profile.csv for a free profile, and the two PNGs."""
    import csv

    from .plotting import plot_fit_acceleration, plot_fit_profile

    kind, count = _parse_profile(profile)
    window = result.profile.window
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    if kind == "free":
        summary.update(_free_summary(result))
        with open(out / "profile.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["x_m", "settlement_mm", "std_mm"])
            for x, z, sd in zip(result.profile.nodes, result.params, result.std):
                w.writerow([f"{x:.6g}", f"{1e3 * z:.6g}", f"{1e3 * sd:.6g}"])
    else:
        p, sd = result.params.reshape(count, 3), result.std.reshape(count, 3)
        scale = np.array([1e3, 1.0, 1.0])
        for j, key in enumerate(("amplitude_mm", "wavelength_m", "centre_m")):
            vals = [_json_float(scale[j] * v) for v in p[:, j]]
            stds = [_json_float(scale[j] * v) for v in sd[:, j]]
            summary[key] = vals[0] if count == 1 else vals
            summary[key + "_std"] = stds[0] if count == 1 else stds
    summary.update(
        loss=result.loss, data_loss=result.data_loss, residual_rms_m_s2=result.residual_rms,
        iterations=result.iterations, converged=bool(result.converged), stop_reason=result.reason,
        profile=profile, window_m=[float(window[0]), float(window[1])],
        speed_kmh=3.6 * exp.speed, x0_m=exp.x0, sensor_offset_m=exp.sensor_offset,
        band_hz=None if exp.band is None else list(exp.band), resolution=resolution,
        vehicle=vehicle,
        multi_starts=int(result.grid.shape[0]), seconds=result.seconds,
    )
    (out / "fit.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot_fit_acceleration(result, exp, out / "fit_acceleration.png")
    plot_fit_profile(result, out / "fit_profile.png")
    return summary


def _json_float(v):
    """None for what JSON cannot hold (an undetermined parameter's infinite std)."""
    v = float(v)
    return v if math.isfinite(v) else None


def _free_summary(result):
    """Cosine-like read-outs of a free-form profile: peak, where, and how long the dip."""
    z, sd, x = result.params, result.std, result.profile.nodes
    k = int(np.argmax(z))
    above = z > 0.05 * z[k]
    i, j = k, k
    while i > 0 and above[i - 1]:
        i -= 1
    while j < len(z) - 1 and above[j + 1]:
        j += 1
    h = result.profile.h
    return {"amplitude_mm": 1e3 * float(z[k]), "amplitude_mm_std": _json_float(1e3 * sd[k]),
            "wavelength_m": float(x[j] - x[i] + 2 * h), "wavelength_m_std": None,
            "centre_m": float(x[k]), "centre_m_std": None}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jaxtrack", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("static", help="stage 1: the track settled under its own weight")
    _add_settlement_args(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_static)
    p = sub.add_parser("run", help="the paper's example: static stage, then both dynamic cases")
    _add_settlement_args(p)
    p.add_argument("--speed-kmh", type=float, default=300.0, help="train speed (km/h)")
    p.add_argument("--irregularity", choices=("none", "chinese-hsr"), default="none",
                   help="random vertical irregularity (Chinese high-speed PSD); default none")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the irregularity sample")
    _add_vehicle_arg(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("sweep", help="grid of runs over amplitude x wavelength (x speed)")
    p.add_argument("--amplitude-mm", default="5:30:6", help="START:STOP:COUNT or a,b,c (mm)")
    p.add_argument("--wavelength-m", default="5:40:8", help="START:STOP:COUNT or a,b,c (m)")
    p.add_argument("--speed-kmh", default="300", help="START:STOP:COUNT or a,b,c (km/h)")
    p.add_argument("--centre-m", type=float, default=70.0, help="centre of the section (m)")
    p.add_argument("--chunk-size", type=int, default=None, help="cases per vmap batch")
    p.add_argument("--max-carbody-acc", type=float, default=None,
                   help="limit on car-body acceleration on the floor over the bogies, "
                        "unfiltered (m/s^2; default 1.3)")
    p.add_argument("--max-unloading-rate", type=float, default=None,
                   help="limit on wheel unloading rate (default 0.6)")
    _add_vehicle_arg(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_sweep)
    p = sub.add_parser("synth", help="a synthetic car-body acceleration record (twin experiments)")
    p.add_argument("--amplitude-mm", default="10", help="settlement amplitude (mm); a comma "
                   "list gives a sum of cosines")
    p.add_argument("--wavelength-m", default="10", help="settlement wavelength (m), or a list")
    p.add_argument("--centre-m", default="70", help="centre of the section (m), or a list")
    p.add_argument("--contact", choices=("exact", "smooth"), default="exact",
                   help="subgrade contact law of the model that makes the record (default exact)")
    p.add_argument("--smooth-width-mm", type=float, default=1e-3,
                   help="width of the smooth contact law (mm)")
    p.add_argument("--speed-kmh", type=float, default=300.0, help="train speed (km/h)")
    p.add_argument("--x0-m", type=float, default=32.5,
                   help="leading wheelset position at the first sample (m)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="record length (s; default: until the rear wheelset is 20 m past)")
    p.add_argument("--rate-hz", type=float, default=500.0, help="sampling rate (Hz)")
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
    p = sub.add_parser("fit", help="fit a settlement profile to a measured acceleration record")
    p.add_argument("record", help="CSV with time_s, carbody_acc_m_s2 [, position_m]")
    p.add_argument("--profile", default="cosine", help="cosine, cosines:K or free")
    p.add_argument("--speed-kmh", type=float, default=None,
                   help="train speed (km/h; default 300, or from position_m when present)")
    p.add_argument("--x0-m", type=float, default=None,
                   help="leading wheelset position at the first sample (m; default 32.5, or "
                        "from position_m)")
    p.add_argument("--window-m", default=None,
                   help="LO:HI (m), the stretch to fit; default: all of it that every wheelset "
                        "crosses during the record")
    p.add_argument("--wavelength-range-m", default="3:40",
                   help="LO:HI (m), allowed cosine wavelengths (default 3:40)")
    p.add_argument("--node-spacing-m", type=float, default=1.0,
                   help="free profile: node spacing (m)")
    p.add_argument("--smoothness-m", type=float, default=100.0,
                   help="free profile: curvature penalty weight (m; default 100)")
    p.add_argument("--band-hz", default=None,
                   help="LO:HI (Hz): band-pass measured and model before comparing")
    p.add_argument("--smooth-width-mm", type=float, default=1e-3,
                   help="width of the smooth contact law used in the fit (mm)")
    p.add_argument("--start", default=None,
                   help="start here instead of the multi-start grid: A_mm,S_m,C_m per cosine "
                        "(cosine profiles) or one value per node in mm (free)")
    p.add_argument("--max-iter", type=int, default=100, help="L-BFGS iterations at most")
    p.add_argument("--adam-steps", type=int, default=15, help="Adam warm-up steps")
    _add_vehicle_arg(p)
    _add_model_args(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_fit)
    args = parser.parse_args(argv)
    _enable_x64()
    try:
        return args.func(args)
    except (ValueError, FloatingPointError) as err:
        print(f"jaxtrack: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
