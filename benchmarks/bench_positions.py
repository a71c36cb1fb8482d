"""Scans of records whose positions are measurements: is every settlement found and fitted,
how far off are the centres, and do their standard deviations cover the truth, measured in
one run.

    python benchmarks/bench_positions.py [--records 100] [--resolution coarse|paper]
                                         [--white-m 0.5] [--drift-m 0.3] [--scale-error 0.001]
                                         [--dropout-s 20] [--seed 0] [--jsonl FILE]
    python benchmarks/bench_positions.py --summarise A.jsonl B.jsonl ...

Each record: 1 km of line from one continuous line run (300 km/h braking at 0.25 m/s^2,
the Chinese PSD's irregularity, 5 % sensor noise), one cosine settlement (amplitude 5-12
mm, wavelength 8-20 m, centre 250-950 m), its own draw of everything. Its positions are
not the simulation's: a 10 Hz log of the leading wheelset over the run, from 30 s before
the record to 30 s after it, with

* white noise of ``--white-m`` RMS (GNSS);
* a slow drift, an Ornstein-Uhlenbeck process of ``--drift-m`` RMS correlated over
  ``DRIFT_TIME`` s (multipath, an odometer's slip);
* an odometer's scale error of ``--scale-error`` with a random sign, about the record's
  first position;
* one dropout of ``--dropout-s`` s (a tunnel), placed at random in the log, so that in
  some records it covers part of the record, in some the settlement.

The record holds the log (``Record.with_position_log``, the white error stated) and the
drift and scale error as stated (``position_drift``, ``position_scale_error``), and is
scanned as ``jaxtrack scan`` scans it. Printed per record: the detections, the fitted
centre against the truth in its std; then the share of settlements found and fitted, the
centres within 1 m (apart and for settlements passed inside the dropout), and the share
of centres within +-1 and +-2 stds of the truth with binomial 95 % intervals (Wilson); the
same for amplitude and wavelength; wall time per record, compile time, peak memory.
``--jsonl`` also writes each record's truth and detection as a line of JSON, and
``--summarise`` prints the summary over such files (runs with other ``--seed``s in
parallel processes: one core each).
"""

import argparse
import dataclasses
import importlib
import json
import math
import resource
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from _stats import wilson  # noqa: E402

import jaxtrack as jt  # noqa: E402
from jaxtrack.line import synthesize_line  # noqa: E402
from jaxtrack.resolution import model_resolution  # noqa: E402

sc = importlib.import_module("jaxtrack.inference.scan")
_COMPILE = []

SPEED = 300.0 / 3.6  # m/s at the record's first sample
BRAKING = -0.25  # m/s^2
X0 = 150.0  # m, the leading wheelset at the record's first sample
LENGTH = 1000.0  # m
LOG_RATE = 10.0  # Hz
LOG_MARGIN = 30.0  # s of log before and after the record
DRIFT_TIME = 120.0  # s, the drift's correlation time: "over minutes"


def _on_event(name, seconds, **_):
    if name == "/jax/core/compile/backend_compile_duration":
        _COMPILE.append(seconds)


def _true_position(t, t0):
    # the synthesised run's kinematics, continued beyond the record at the same braking
    s = t - t0
    return X0 + SPEED * s + 0.5 * BRAKING * s * s


def _position_log(rng, t0, t1, args):
    """(times, fixes, the dropout's (start, end) s) of one record's log."""
    t = np.arange(t0 - LOG_MARGIN, t1 + LOG_MARGIN, 1.0 / LOG_RATE)
    x = _true_position(t, t0)
    a = math.exp(-1.0 / (LOG_RATE * DRIFT_TIME))
    drift = np.empty(t.size)
    drift[0] = args.drift_m * rng.standard_normal()
    kicks = args.drift_m * math.sqrt(1.0 - a * a) * rng.standard_normal(t.size)
    for k in range(1, t.size):  # a few hundred fixes: a host loop is fine here
        drift[k] = a * drift[k - 1] + kicks[k]
    scale = args.scale_error * rng.choice((-1.0, 1.0))
    fixes = X0 + (1.0 + scale) * (x - X0) + drift + args.white_m * rng.standard_normal(t.size)
    start = rng.uniform(t[0], t[-1] - args.dropout_s)
    keep = (t < start) | (t > start + args.dropout_s)
    return t[keep], fixes[keep], (start, start + args.dropout_s)


KEYS = ("centre_m", "centre_m_std", "position_std_m", "amplitude_mm", "amplitude_mm_std",
        "wavelength_m", "wavelength_m_std", "statistic", "fit_converged")


def _summary(rows):
    n = len(rows)
    found = [r for r in rows if r["detection"] is not None]
    fitted = [r for r in found if r["detection"].get("centre_m_std") is not None]
    print(f"\nfound {len(found)}/{n}, fitted {len(fitted)}/{n}, false detections "
          f"{sum(r['false'] for r in rows)}")
    err = np.array([r["detection"]["centre_m"] - r["truth"][2] for r in fitted])
    inside = np.array([r["inside_dropout"] for r in fitted], bool)
    for name, sel in (("outside the dropout", ~inside), ("inside the dropout", inside)):
        if sel.any():
            print(f"centres {name}: {int(np.sum(np.abs(err[sel]) <= 1.0))}/{int(sel.sum())} within "
                  f"1 m, RMS error {np.sqrt(np.mean(err[sel] ** 2)):.2f} m, largest "
                  f"{np.max(np.abs(err[sel])):.2f} m")
    for name, key, j in (("centre", "centre_m", 2), ("amplitude", "amplitude_mm", 0),
                         ("wavelength", "wavelength_m", 1)):
        z = np.array([(r["detection"][key] - r["truth"][j]) / r["detection"][key + "_std"]
                      for r in fitted])
        line = [f"{name:10s}"]
        for k in (1.0, 2.0):
            hit = int(np.sum(np.abs(z) <= k))
            lo, hi = wilson(hit, z.size)
            line.append(f"+-{k:g} std {100 * hit / z.size:5.1f} % [{100 * lo:4.1f}-{100 * hi:5.1f} %]")
        print("  ".join(line) + f"  (z RMS {np.sqrt(np.mean(z ** 2)):.2f})")
    print(f"per record median {np.median([r['seconds'] for r in rows]):.0f} s")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--records", type=int, default=100)
    ap.add_argument("--resolution", choices=("paper", "coarse"), default="coarse")
    ap.add_argument("--white-m", type=float, default=0.5)
    ap.add_argument("--drift-m", type=float, default=0.3)
    ap.add_argument("--scale-error", type=float, default=0.001)
    ap.add_argument("--dropout-s", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jsonl", default=None)
    ap.add_argument("--summarise", nargs="+", default=None)
    args = ap.parse_args()
    if args.summarise:
        rows = []
        for path in args.summarise:
            with open(path) as fh:
                rows += [json.loads(line) for line in fh]
        _summary(rows)
        return
    jax.monitoring.register_event_duration_secs_listener(_on_event)
    t_all = time.perf_counter()
    track = jt.Track(n_slabs=sc.SCAN_SLABS)
    modes, dt = model_resolution(track, args.resolution)
    seg_modes, _ = model_resolution(jt.Track(), args.resolution)
    print(f"resolution {args.resolution}; positions: 10 Hz log, white {args.white_m:g} m, drift "
          f"{args.drift_m:g} m RMS over {DRIFT_TIME:g} s, scale error {args.scale_error:g}, one "
          f"{args.dropout_s:g} s dropout", flush=True)
    rng = np.random.default_rng(args.seed)
    rows, seconds = [], []
    for i in range(args.records):
        truth = jt.CosineSettlement(1e-3 * rng.uniform(5.0, 12.0), rng.uniform(8.0, 20.0),
                                    rng.uniform(250.0, 950.0))
        t0 = time.perf_counter()
        clean = synthesize_line(truth, speed=SPEED, length=LENGTH, x0=X0,
                                acceleration=BRAKING, noise=0.05,
                                key=jax.random.PRNGKey(10_000 + 1000 * args.seed + i),
                                irregularity_key=jax.random.PRNGKey(20_000 + 1000 * args.seed + i),
                                modes=seg_modes, dt=dt)
        t_log, fixes, gap = _position_log(rng, float(clean.time[0]), float(clean.time[-1]), args)
        rec = jt.Record(time=clean.time, acc=clean.acc, source=f"record {i}").with_position_log(
            t_log, fixes, error=args.white_m)
        rec = dataclasses.replace(rec, position_drift=args.drift_m,
                                  position_scale_error=args.scale_error)
        res = sc.scan(rec, track=track, modes=modes, dt=dt, key=jax.random.PRNGKey(1000 * args.seed + i),
                      progress=None)
        seconds.append(time.perf_counter() - t0)
        c = float(truth.centre)
        passed = float(np.interp(c, _true_position(clean.time, clean.time[0]), clean.time))
        inside = gap[0] <= passed <= gap[1]
        near = [d for d in res.detections if abs(d["centre_m"] - c) < 10.0]
        others = [d for d in res.detections if d not in near]
        d = min(near, key=lambda d: abs(d["centre_m"] - c)) if near else None
        rows.append({"truth": [float(truth.amplitude) * 1e3, float(truth.wavelength), c],
                     "detection": None if d is None else {k: d.get(k) for k in KEYS},
                     "inside_dropout": bool(inside), "false": len(others),
                     "seconds": seconds[-1]})
        if args.jsonl:
            with open(args.jsonl, "a") as fh:
                fh.write(json.dumps(rows[-1]) + "\n")
        head = (f"record {i:3d} ({seconds[-1]:5.1f} s): truth {1e3 * float(truth.amplitude):5.2f} "
                f"mm {float(truth.wavelength):5.2f} m {c:6.1f} m{' (in the dropout)' if inside else ''}")
        if d is None:
            print(head + " | MISSED", flush=True)
        else:
            fitted = d.get("centre_m_std") is not None
            print(head + f" | {d['amplitude_mm']:5.2f} mm {d['wavelength_m']:5.2f} m "
                  f"{d['centre_m']:6.1f} +- {d.get('centre_m_std') or math.nan:.2f} m (position "
                  f"{d.get('position_std_m') or math.nan:.2f}): {d['centre_m'] - c:+.2f} m = "
                  f"{(d['centre_m'] - c) / d['centre_m_std'] if fitted else math.nan:+.2f} std"
                  + ("" if fitted else " NOT FITTED")
                  + (f"; {len(others)} false" if others else ""), flush=True)

    _summary(rows)
    print(f"first record {seconds[0]:.0f} s; wall "
          f"{time.perf_counter() - t_all:.0f} s; compile {sum(_COMPILE):.0f} s in {len(_COMPILE)} "
          f"programs; peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
