"""The accelerometer's bias: what profiling it out costs a settlement's likelihood ratio, and
what a biased sensor costs without it, measured in one run.

    python benchmarks/bench_bias.py [--resolution coarse|paper] [--bias-m-s2 0.02]
                                    [--drift-m-s2 0.05]

The README's 1 km record (three settlements: 6.2 mm / 18.4 m, 8.8 mm / 11.6 m,
8.0 mm / 8.3 m; irregularity, 5 % noise, braking) is synthesised at ``--resolution``;
then the scan's statistic (its first round: levels from every window, no detection taken
out) is evaluated on it

* as recorded, with the bias model ``none`` (a sensor without bias: the record's mean is
  information) and ``drift`` (the default: a bias drifting linearly over each window,
  profiled out);
* with a bias of ``--bias-m-s2`` drifting by ``--drift-m-s2`` over the record, and once
  more with a DC-coupled sensor's 1 g on top, under both models.

Printed: each settlement's likelihood ratio (the highest within 5 m of its centre) and
its ratio to the unbiased record's under ``none``; each template's information kept by
profiling (``m' Q m / m' Sigma^-1 m``, the expected likelihood ratio's share, at the
estimated levels, worst over the noise bins); the line's bias as the scan reports it;
wall time and compile time of the model parts.
"""

import argparse
import dataclasses
import resource
import tempfile
import time

import jax
import numpy as np

from jaxtrack.cli import main
from jaxtrack.contact import SmoothContact
from jaxtrack.inference.bias import bias_basis
from jaxtrack.inference.scan import DEFAULT_WAVELENGTHS, LEAD, SCAN_SLABS, TAIL
from jaxtrack.inference.scan.detection import line_bias, noise_levels
from jaxtrack.inference.scan.model import Line, ScanModel, local_speed
from jaxtrack.record import STANDARD_GRAVITY, read_record
from jaxtrack.resolution import model_resolution
from jaxtrack.track import Track
from jaxtrack.vehicle import Vehicle

CENTRES = (400.0, 800.0, 1000.0)
_COMPILE = []


def _on_event(name, seconds, **_):
    if name == "/jax/core/compile/backend_compile_duration":
        _COMPILE.append(seconds)


def _peaks(model, line, levels):
    """LR at each settlement: the highest within 5 m of its centre."""
    H, E = model.filters(*levels)
    a, b = line.pieces[0]
    bins = model.window_bins(line, a, b)
    st, _, _ = model.evaluate(line.y[a:b].copy(), bins, H, E, 0, b - a - model.n + 1)
    at = line.x[a:b - model.n + 1] + LEAD
    return [float(st[np.abs(at - c) < 5.0].max()) for c in CENTRES]


def main_(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", default="coarse", choices=("coarse", "paper"))
    ap.add_argument("--bias-m-s2", type=float, default=0.02)
    ap.add_argument("--drift-m-s2", type=float, default=0.05)
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    jax.monitoring.register_event_duration_secs_listener(_on_event)

    with tempfile.TemporaryDirectory() as tmp:
        path = f"{tmp}/line.csv"
        t0 = time.perf_counter()
        assert main(["synth", "--line-m", "1000", "--x0-m", "150", "--amplitude-mm",
                     "6.2,8.8,8.0", "--wavelength-m", "18.4,11.6,8.3", "--centre-m",
                     "400,800,1000", "--braking-m-s2", "0.25", "--noise", "0.05",
                     "--irregularity", "chinese-hsr", "--seed", "3", "--resolution",
                     args.resolution, "--out", path]) == 0
        print(f"synthesised in {time.perf_counter() - t0:.0f} s")
        record = read_record(path).smoothed()

    t, x = record.time, record.position
    v = local_speed(t, x, span=0.5)
    vehicle, track = Vehicle(), Track(n_slabs=SCAN_SLABS)
    modes, dt = model_resolution(track, args.resolution)
    wavelengths = np.asarray(DEFAULT_WAVELENGTHS)
    reach = LEAD + 0.5 * wavelengths.max() + vehicle.wheelset_span + TAIL
    rate = 1.0 / float(np.median(np.diff(t)))
    n = int(np.ceil(reach / v.min() * rate))
    drift = args.bias_m_s2 + args.drift_m_s2 * (t - t[0]) / (t[-1] - t[0])
    records = {"as recorded": record,
               "biased": dataclasses.replace(record, acc=record.acc + drift),
               "biased + 1 g": dataclasses.replace(record, acc=record.acc + drift
                                                   + STANDARD_GRAVITY)}
    models, seconds = {}, {}
    for name, terms in (("none", 0), ("drift", 2)):
        t0, c0 = time.perf_counter(), len(_COMPILE)
        models[name] = ScanModel.build(Line.of(record, n, v), n=n, rate=rate, reach=reach,
                                       wavelengths=wavelengths, track=track, vehicle=vehicle,
                                       contact=SmoothContact(), sensor_offset=0.0, sensor_car=0,
                                       modes=modes, dt=dt, bias=terms)
        seconds[name] = (time.perf_counter() - t0, sum(_COMPILE[c0:]))
        print(f"model parts, bias {name}: {seconds[name][0]:.1f} s ({seconds[name][1]:.1f} s "
              "compiling; the templates are shared)")

    print(f"\nlikelihood ratio at each settlement ({args.resolution} resolution; bias "
          f"{args.bias_m_s2:g} m/s^2 drifting by {args.drift_m_s2:g} m/s^2 over the record):")
    print(f"{'record':14s} {'bias model':10s} " + " ".join(f"{c:>8.0f} m" for c in CENTRES)
          + "   ratio to the unbiased record under 'none'")
    reference = None
    for rname, rec in records.items():
        for mname, model in models.items():
            line = Line.of(rec, n, v)
            try:
                levels = noise_levels(model, line)
                lr = _peaks(model, line, levels)
            except ValueError as err:
                print(f"{rname:14s} {mname:10s} refused: {err}")
                continue
            reference = lr if reference is None else reference
            ratios = " ".join(f"{a / b:.3f}" for a, b in zip(lr, reference))
            print(f"{rname:14s} {mname:10s} " + " ".join(f"{q:10.1f}" for q in lr)
                  + f"   {ratios}")
            if mname == "drift":
                b = line_bias(model, line, levels)
                print(f"{'':25s}line bias: median {b['bias_m_s2']['median']:.4g} m/s^2 "
                      f"({b['bias_m_s2']['min']:.4g} to {b['bias_m_s2']['max']:.4g}; std "
                      f"{b['bias_m_s2_std']:.2g} a window), drift median "
                      f"{b['drift_m_s3']['median']:.3g} m/s^3 (true "
                      f"{args.drift_m_s2 / (t[-1] - t[0]):.3g})")

    print("\ntemplate information kept by profiling the bias (worst noise bin):")
    full, drift_model = models["none"], models["drift"]
    levels = noise_levels(full, Line.of(record, n, v))
    Bb = bias_basis(np.arange(n) / rate, 2)
    for g, w in enumerate(wavelengths):
        kept = []
        for bk in range(full.n_bins):
            m = full.M[bk, g]
            var_full = levels[0] * full.lam[bk] + levels[1]
            var_drift = levels[0] * drift_model.lam[bk] + levels[1]
            info_full = np.sum((full.U[bk].T @ m) ** 2 / var_full)
            info_drift = np.sum((drift_model.U[bk].T @ m) ** 2 / var_drift)
            kept.append(info_drift / info_full)
        share = float(np.max(np.abs(Bb.T @ full.M[:, g].T)) / np.max(np.linalg.norm(
            full.M[:, g], axis=-1)))
        print(f"  {w:5.1f} m: {min(kept):.4f} (template's largest share along 1, t: "
              f"{share:.3f})")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak memory {peak:.0f} MB; compile {sum(_COMPILE):.1f} s in all")


if __name__ == "__main__":
    main_()
