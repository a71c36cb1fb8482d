"""The accelerator check: the default run, a sweep batch, gradients and a 1 km scan, each
timed on the platform JAX finds, against this script's own CPU figures.

    python benchmarks/device_check.py [--batch 256] [--scan-km 1.0] [--no-scan]
                                      [--reference benchmarks/results/device_check_cpu.json]
                                      [--write-reference]

Run by ``benchmarks/device_check.sh`` (which installs jaxtrack without dependencies into
the machine's own JAX and prints the versions). Each item prints compile time (the first
call less the second) and the warm time; with a reference (the same script's figures on
CPU, written with ``--write-reference`` under ``JAX_PLATFORMS=cpu``) the ratio CPU /
here. Peak host memory and, on a GPU, the device's peak bytes in use at the end.

Items:

* ``run``: ``simulate`` of the paper's example (10 000 steps, contact failure).
* ``sweep``: one ``sweep`` batch of ``--batch`` amplitudes (per case).
* ``grad``: reverse-mode gradient of the smooth peak wheel force with respect to
  (amplitude, wavelength, centre, subgrade modulus, speed), and the forward run.
* ``scan``: ``scan`` of a ``--scan-km`` synthetic line (two cosine settlements,
  irregularity, 5 % noise) at the coarse preset, fits included; the line's synthesis is
  timed apart.
"""

import argparse
import json
import os
import platform
import resource
import time


def _timed(call):
    t0 = time.perf_counter()
    out = call()
    return out, time.perf_counter() - t0


def _block(x):
    import jax

    jax.tree_util.tree_map(lambda a: a.block_until_ready() if hasattr(a, "block_until_ready")
                           else a, x)
    return x


def _first_and_warm(call):
    _, first = _timed(lambda: _block(call()))
    _, warm = _timed(lambda: _block(call()))
    return {"compile_s": max(first - warm, 0.0), "warm_s": warm}


def item_run(jt):
    scenario = jt.Scenario(jt.Track(), jt.Vehicle(), jt.CosineSettlement())
    return _first_and_warm(lambda: jt.simulate(scenario).wheel_force)


def item_sweep(jt, batch):
    import numpy as np

    amps = np.linspace(0.002, 0.02, batch)
    out = _first_and_warm(lambda: jt.sweep(amps, [10.0], chunk_size=batch,
                                           progress=None).metrics)
    out["per_case_s"] = out["warm_s"] / batch
    return out


def item_grad(jt):
    import dataclasses

    import jax
    import jax.numpy as jnp

    from jaxtrack import metrics

    track, vehicle = jt.Track(), jt.Vehicle()

    def metric(p):
        tr = dataclasses.replace(track, subgrade_modulus=p[3])
        r = jt.simulate(jt.Scenario(tr, vehicle, jt.CosineSettlement(p[0], p[1], p[2]),
                                    speed=p[4], contact=jt.SmoothContact(1e-6)), duration=1.0)
        return metrics.peak_wheel_force(r, smooth=True)

    p0 = jnp.array([0.010, 10.0, 70.0, 1.9e8, 300 / 3.6])
    fwd, grad = jax.jit(metric), jax.jit(jax.grad(metric))
    out = _first_and_warm(lambda: grad(p0))
    out["forward_s"] = _first_and_warm(lambda: fwd(p0))["warm_s"]
    out["x_forward"] = out["warm_s"] / out["forward_s"]
    return out


def item_scan(jt, km):
    import jax

    from jaxtrack.inference.scan import SCAN_SLABS
    from jaxtrack.line import synthesize_line
    from jaxtrack.resolution import model_resolution

    seg_modes, dt = model_resolution(jt.Track(), "coarse")
    track = jt.Track(n_slabs=SCAN_SLABS)
    modes, _ = model_resolution(track, "coarse")
    length = 1000.0 * km
    truth = jt.SettlementSum((jt.CosineSettlement(0.008, 12.0, 150.0 + 0.35 * length),
                              jt.CosineSettlement(0.006, 18.0, 150.0 + 0.75 * length)))
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    rec, synth_s = _timed(lambda: synthesize_line(
        truth, speed=300 / 3.6, length=length, x0=80.0, acceleration=-0.25, noise=0.05,
        key=k1, irregularity_key=k2, modes=seg_modes, dt=dt))
    res, scan_s = _timed(lambda: jt.scan(rec, track=track, modes=modes, dt=dt,
                                         calibration_km=100, progress=None))
    found = [round(d["centre_m"], 1) for d in res.detections]
    return {"synthesis_s": synth_s, "scan_s": scan_s, "km_per_min": km / (scan_s / 60.0),
            "detections_m": found}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--scan-km", type=float, default=1.0)
    ap.add_argument("--no-scan", action="store_true")
    ap.add_argument("--reference", default=os.path.join(os.path.dirname(__file__), "results",
                                                        "device_check_cpu.json"))
    ap.add_argument("--write-reference", action="store_true",
                    help="write this run's figures as the CPU reference")
    args = ap.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)
    import jaxtrack as jt

    dev = jax.devices()[0]
    where = f"{dev.platform}: {dev.device_kind} x{jax.device_count()}"
    print(f"jax {jax.__version__}, {where}, float64, python {platform.python_version()}")
    results = {"device": where, "batch": args.batch, "scan_km": args.scan_km}
    items = [("run", lambda: item_run(jt)), ("sweep", lambda: item_sweep(jt, args.batch)),
             ("grad", lambda: item_grad(jt))]
    if not args.no_scan:
        items.append(("scan", lambda: item_scan(jt, args.scan_km)))
    for name, call in items:
        results[name], seconds = _timed(call)
        print(f"  {name}: {seconds:.1f} s in all", flush=True)
    results["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    stats = getattr(dev, "memory_stats", lambda: None)()
    if stats:
        results["device_peak_bytes"] = stats.get("peak_bytes_in_use")

    ref = None
    if os.path.exists(args.reference) and not args.write_reference:
        with open(args.reference) as fh:
            ref = json.load(fh)
    rows = [("run: warm s", ("run", "warm_s")), ("run: compile s", ("run", "compile_s")),
            ("sweep: s per case", ("sweep", "per_case_s")),
            ("sweep: compile s", ("sweep", "compile_s")),
            ("grad: warm s", ("grad", "warm_s")), ("grad: x forward", ("grad", "x_forward")),
            ("grad: compile s", ("grad", "compile_s")),
            ("scan: line synthesis s", ("scan", "synthesis_s")), ("scan: s", ("scan", "scan_s")),
            ("scan: km per min", ("scan", "km_per_min"))]
    cpu = ref["device"] if ref else "no reference"
    print(f"\n{'item':24s} {'here':>10s} {'CPU ref':>10s} {'CPU / here':>11s}   (CPU ref: {cpu})")
    for label, (a, b) in rows:
        here = results.get(a, {}).get(b)
        if here is None:
            continue
        there = (ref or {}).get(a, {}).get(b) if ref and ref.get("batch") == args.batch else None
        ratio = f"{there / here:11.2f}" if there and here else f"{'-':>11s}"
        print(f"{label:24s} {here:10.4g} {there if there is not None else '-':>10} {ratio}")
    if "scan" in results:
        print(f"scan detections (m): {results['scan']['detections_m']}")
    print(f"peak host RSS {results['peak_rss_mib']:.0f} MiB"
          + (f", device peak {results['device_peak_bytes'] / 2**20:.0f} MiB"
             if results.get("device_peak_bytes") else ""))
    if args.write_reference:
        os.makedirs(os.path.dirname(args.reference), exist_ok=True)
        with open(args.reference, "w") as fh:
            json.dump(results, fh, indent=1)
        print(f"wrote {args.reference}")


if __name__ == "__main__":
    main()
