"""The ``jaxtrack`` command line. Units at this edge: mm, kN, km/h, named in the output."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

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
    args = parser.parse_args(argv)
    _enable_x64()
    try:
        return args.func(args)
    except ValueError as err:
        print(f"jaxtrack: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
