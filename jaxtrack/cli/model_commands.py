"""The model's commands: the static stage, the paper's run, the sweep."""

from __future__ import annotations

import json
import pathlib

import numpy as np

from .options import (
    KMH,
    add_cars_arg,
    add_settlement_args,
    add_track_arg,
    add_vehicle_arg,
    paper_case,
    parse_grid,
    report_results,
    static_case,
    track_base,
    train_of,
)


def _cmd_static(args) -> int:
    import numpy as np

    from ..summary import static_summary

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    track, settlement, _, result = static_case(args)
    summary = static_summary(result)
    (out / "static.json").write_text(json.dumps(summary, indent=2) + "\n")
    # the family's own layers (CRTS I: x_slab_m, z_slab_mm, mortar_force_kN) beside the rest,
    # in the edge's units by their names' convention (StaticResult.layers); anything else SI
    edge = {"x": ("m", 1.0), "z": ("mm", 1e3), "force": ("kN", 1e-3)}
    layers = {}
    for name, value in result.layers.items():
        kind = "force" if name.endswith("_force") else name.split("_", 1)[0]
        unit, scale = edge.get(kind, ("SI", 1.0))
        layers[f"{name}_{unit}"] = scale * np.asarray(value)
    np.savez(
        out / "static.npz",
        x_rail_m=result.x_rail, z_rail_mm=1e3 * np.asarray(result.z_rail),
        x_base_m=result.x_base, z_base_mm=1e3 * np.asarray(result.z_base),
        settlement_mm=1e3 * np.asarray(result.settlement), gap_mm=1e3 * np.asarray(result.gap),
        contact=result.contact, fastener_force_kN=1e-3 * np.asarray(result.fastener_force),
        subgrade_force_kN=1e-3 * np.asarray(result.subgrade_force), **layers,
    )
    args.figures.draw("plot_static_deflections", result, out / "fig10_static_deflections.png")
    args.figures.draw("plot_static_forces", result, out / "fig11_static_forces.png")
    print(f"static settlement {args.amplitude_mm:g} mm / {args.wavelength_m:g} m at "
          f"x = {args.centre_m:g} m, contact {args.contact}")
    for key, value in summary.items():
        print(f"  {key:32s} {value:10.4g}")
    print(f"wrote {out}/static.json, static.npz, fig10_static_deflections.png, "
          "fig11_static_forces.png")
    return report_results([("static contact iteration", result.result)])


# exit status of a command whose outputs were written but an inner solve did not converge
def _cmd_run(args) -> int:
    import jax
    import numpy as np

    from .. import Scenario, sample_irregularity, simulate
    from ..scenario import layout_for
    from ..summary import (
        DYNAMIC_KEYS,
        car_summaries,
        dynamic_summary,
        leading_wheel_summary,
        static_summary,
    )

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    vehicle = train_of(args)
    track, settlement, law, static = static_case(args, vehicle)
    _, x0, _ = layout_for(vehicle, args.wavelength_m, args.centre_m, base=track_base(args))
    summary = {"static": static_summary(static), "dynamic": {}}
    # drawn while the dynamic runs compute, when the command runs as a process
    args.figures.draw("plot_static_deflections", static, out / "fig10_static_deflections.png")
    args.figures.draw("plot_static_forces", static, out / "fig11_static_forces.png")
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
    lo, hi = (float(v) for v in settlement.section)
    window = (lo - 15.0, hi + 15.0)
    for case, run in zip(("contact_failure", "perfect_contact"), scenario.with_perfect_contact()):
        r = simulate(run)
        results[case] = r
        if case == "contact_failure":  # drawn while the second case runs
            args.figures.draw("plot_rail_snapshots", r, (0.30, 0.39, 0.45, 0.57, 0.75), window,
                              out / "fig13_rail_displacement.png")
            args.figures.draw("plot_force_maps", r, window, out / "fig14_force_maps.png")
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
    args.figures.draw("plot_vehicle_response", results["contact_failure"],
                      results["perfect_contact"], out / "fig12_vehicle_response.png")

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
    return report_results([("static contact iteration", static.result)]
                           + [(f"{case}: initial state's contact iteration", r.result)
                              for case, r in results.items()])


def _cmd_sweep(args) -> int:
    import csv

    from ..sweep import ACC_LIMIT_METRIC, DEFAULT_LIMITS, SWEEP_METRICS, settlement_limits, sweep

    amplitudes = 1e-3 * parse_grid(args.amplitude_mm, "--amplitude-mm")
    wavelengths = parse_grid(args.wavelength_m, "--wavelength-m")
    speeds = parse_grid(args.speed_kmh, "--speed-kmh") / KMH
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = sweep(amplitudes, wavelengths, speeds, centre=args.centre_m,
                   vehicle=train_of(args), chunk_size=args.chunk_size,
                   base_track=track_base(args))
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
            args.figures.draw("plot_sweep_metric", result, name, out / f"sweep_{name}.png")
    args.figures.draw("plot_limit_curves", result, amp, status, limits, out / "sweep_limits.png")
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
    return report_results([(f"inner solves of {len(bad)} case(s) ({'; '.join(bad[:5])}"
                             f"{' ...' if len(bad) > 5 else ''})", codes)] if bad else [])


def static_args(p):
    add_settlement_args(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_static)


def run_args(p):
    from ..dynamics import DEFAULT_SPEED

    add_settlement_args(p)
    p.add_argument("--speed-kmh", type=float, default=KMH * DEFAULT_SPEED, help="train speed (km/h)")
    p.add_argument("--irregularity", choices=("none", "chinese-hsr"), default="none",
                   help="random vertical irregularity (Chinese high-speed PSD); default none")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the irregularity sample")
    add_vehicle_arg(p)
    add_cars_arg(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_run)


def sweep_args(p):
    from ..dynamics import DEFAULT_SPEED

    paper = paper_case()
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
    add_vehicle_arg(p)
    add_cars_arg(p)
    add_track_arg(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_sweep)


