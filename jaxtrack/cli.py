"""The ``jaxtrack`` command line. Units at this edge: mm, kN, km/h, named in the output."""

from __future__ import annotations

import argparse
import json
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

    from . import Vehicle, sample_irregularity, simulate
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
    results, leading = {}, {}
    for case, perfect in (("contact_failure", False), ("perfect_contact", True)):
        r = simulate(track, Vehicle(), settlement, speed=speed, contact=law,
                     perfect_contact=perfect, irregularity=irregularity)
        results[case] = r
        summary["dynamic"][case] = dynamic_summary(r)
        leading[case] = leading_wheel_summary(r, settlement.section)
        np.savez(
            out / f"dynamic_{case}.npz",
            t_s=r.t, wheel_x_m=r.wheel_x, wheel_force_kN=1e-3 * np.asarray(r.wheel_force),
            carbody_acc_m_s2=r.carbody_acc, carbody_pitch_acc_rad_s2=r.carbody_pitch_acc,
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
          f"{args.centre_m:g} m, {args.speed_kmh:g} km/h, contact {args.contact}, "
          f"irregularity {args.irregularity}")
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
    from .sweep import DEFAULT_LIMITS, SWEEP_METRICS, settlement_limits, sweep

    amplitudes = 1e-3 * parse_grid(args.amplitude_mm, "--amplitude-mm")
    wavelengths = parse_grid(args.wavelength_m, "--wavelength-m")
    speeds = parse_grid(args.speed_kmh, "--speed-kmh") / 3.6
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = sweep(amplitudes, wavelengths, speeds, centre=args.centre_m,
                   chunk_size=args.chunk_size)
    limits = dict(DEFAULT_LIMITS)
    if args.max_carbody_acc is not None:
        limits["max_carbody_acc"] = args.max_carbody_acc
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
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("sweep", help="grid of runs over amplitude x wavelength (x speed)")
    p.add_argument("--amplitude-mm", default="5:30:6", help="START:STOP:COUNT or a,b,c (mm)")
    p.add_argument("--wavelength-m", default="5:40:8", help="START:STOP:COUNT or a,b,c (m)")
    p.add_argument("--speed-kmh", default="300", help="START:STOP:COUNT or a,b,c (km/h)")
    p.add_argument("--centre-m", type=float, default=70.0, help="centre of the section (m)")
    p.add_argument("--chunk-size", type=int, default=None, help="cases per vmap batch")
    p.add_argument("--max-carbody-acc", type=float, default=None,
                   help="limit on car-body acceleration (m/s^2; default 1.3)")
    p.add_argument("--max-unloading-rate", type=float, default=None,
                   help="limit on wheel unloading rate (default 0.6)")
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_sweep)
    args = parser.parse_args(argv)
    _enable_x64()
    try:
        return args.func(args)
    except ValueError as err:
        print(f"jaxtrack: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
