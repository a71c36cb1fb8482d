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
    return track, settlement, solve_static(track, settlement, contact=law)


def _cmd_static(args) -> int:
    import numpy as np

    from .plotting import plot_static_deflections, plot_static_forces
    from .summary import static_summary

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    track, settlement, result = _static_case(args)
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jaxtrack", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("static", help="stage 1: the track settled under its own weight")
    _add_settlement_args(p)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_static)
    args = parser.parse_args(argv)
    _enable_x64()
    try:
        return args.func(args)
    except ValueError as err:
        print(f"jaxtrack: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
