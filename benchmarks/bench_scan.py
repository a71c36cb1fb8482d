"""Line scan: km of record scanned per minute, what it finds, its false-alarm rate, and the
moving track segment's cost against one long track, measured in one run.

    python benchmarks/bench_scan.py [--resolution paper|coarse] [--records 3] [--null 40]
                                    [--km 1] [--no-baseline]

* **Line synthesis**: ``line.simulate_line`` over 2.5 s (210 m) on its 150 m segment
  against ``simulate`` on one 400 m track holding the same stretch (what a line run would
  cost without the moving segment; the ratio grows with the line's length).
* **Scan**: ``--records`` synthetic 1 km records (three cosine settlements, amplitude
  5-12 mm, wavelength 8-20 m, at least 150 m apart, random irregularity, 5 % noise, from
  300 km/h braking at 0.25 m/s^2, 0.25 / K over K km; each from one continuous line run), scanned one by one
  in one process: km per minute, the share of the time spent compiling (JAX's compile
  events), peak memory, each settlement against the truth, and the highest peak each
  detection left within a window's reach once taken out, against what the side-lobe rule
  (``detection.same``: ``FIT_ERROR``) merges.
* **Long records**: ``--km K`` makes each record K km long (three settlements per km);
  the process's memory mappings are printed after every detection fit (flat after the
  first few: each fit reuses the compiled programs of the first of its layout).
* **Baseline**: the scan without templates, one ``fit`` (multi-start grid, correlated
  noise) per window of the record (windows half a scan window apart): two windows timed,
  the kilometre's windows extrapolated.
* **False alarms**: ``--null`` settlement-free 1 km records (irregularity and noise
  only), scanned without fits: detections per km against the rate asked for, with the
  95 % Poisson interval of the count.
"""

import argparse
import importlib
import math
import resource
import time

import jax
import numpy as np

import jaxtrack as jt
from jaxtrack.inference.experiment import Experiment
from jaxtrack.inference.fitting import fit
from jaxtrack.inference.profiles import CosineProfile
from jaxtrack.line import simulate_line, synthesize_line
from jaxtrack.resolution import model_resolution

sc = importlib.import_module("jaxtrack.inference.scan")
_COMPILE = []


def _on_event(name, seconds, **_):
    if name == "/jax/core/compile/backend_compile_duration":
        _COMPILE.append(seconds)


def _truths(rng, km=1):
    centres = []
    while len(centres) < 3 * km:
        c = rng.uniform(250.0, 1000.0 * km)
        if all(abs(c - o) >= 150.0 for o in centres):
            centres.append(c)
    return tuple(jt.CosineSettlement(1e-3 * rng.uniform(5.0, 12.0), rng.uniform(8.0, 20.0), c)
                 for c in sorted(centres))


def _map_count():
    with open("/proc/self/maps") as fh:
        return sum(1 for _ in fh)


def _leftovers(res, false, truth):
    """Per true settlement detected: (the highest peak it left within a window's reach, off
    its place, once taken out; the highest a peak there may be and still be merged into it
    by detection.same; [the peaks above the threshold there: merged into it, false detections])."""
    reach = res.info["window_samples"] / res.info["rate_hz"] * min(res.info["speed_range_m_s"])
    out = []
    for s in truth:
        d = next((d for d in res.detections if abs(d["centre_m"] - float(s.centre)) < 5.0), None)
        if d is None:
            continue
        off = 0.5 * (d["wavelength_m"] + float(s.wavelength))
        mine = [q["statistic"] for q in res.info["merged_peaks"]
                if q["detection_centre_m"] == d["centre_m"]
                and abs(q["centre_m"] - d["centre_m"]) >= off]
        mine += [f["statistic"] for f in false if off <= abs(f["centre_m"] - d["centre_m"]) < reach]
        error = sc.FIT_ERROR if d.get("fit_converged") else sc.TEMPLATE_ERROR
        bound = (error * math.sqrt(d["statistic"]) + math.sqrt(res.threshold)) ** 2
        print(f"  {float(s.centre):.1f} m (LR {d['statistic']:.3g}): the highest peak it left "
              f"within reach LR {d['leftover_statistic']:.3g} (merged up to {bound:.3g}); above "
              "the threshold there: " + (", ".join(f"{q:.3g}" for q in mine) or "none"))
        out.append((d["leftover_statistic"], bound, mine))
    return out


def _record(key, settlement, model, km=1):
    k1, k2 = jax.random.split(key)
    # braking that loses as much speed over the record as 0.25 m/s^2 over a km (3.6 %):
    # one scan's windows are sized for its slowest speed and must fit the model track
    return synthesize_line(settlement, speed=300 / 3.6, length=1000.0 * km, x0=150.0,
                           acceleration=-0.25 / km, noise=0.05, key=k1, irregularity_key=k2,
                           **model)


def line_cost(model):
    long = jt.Track(n_slabs=80)
    irr = jt.sample_irregularity(jax.random.PRNGKey(1), long.x_start, long.x_end)
    scn = jt.Scenario(settlement=jt.CosineSettlement(0.010, 10.0, 152.5), irregularity=irr,
                      x0=55.0)
    m = {"modes": model["modes"], "dt": model["dt"]}
    times = {}
    for name, call in (("line", lambda: simulate_line(scn, duration=2.5, **m)),
                       ("long", lambda: jt.simulate(scn.replace(track=long), duration=2.5,
                                                    modes=long.default_modes()
                                                    if model["resolution"] == "paper"
                                                    else model_resolution(
                                                        long, model["resolution"])[0],
                                                    dt=model["dt"]))):
        call().carbody_acc.block_until_ready()  # compile
        t0 = time.perf_counter()
        call().carbody_acc.block_until_ready()
        times[name] = time.perf_counter() - t0
    print(f"line run, 2.5 s over 210 m: moving 150 m segment {times['line']:.2f} s, one 400 m "
          f"track {times['long']:.2f} s: ratio {times['line'] / times['long']:.2f}")


def baseline_per_window(rec, model, n_window, stride):
    """Seconds per kilometre of one full fit per window, from two windows."""
    seconds = []
    for first in (0, stride):
        k = first + np.arange(n_window)
        shift = 5.0 * round((rec.position[first] + sc.LEAD - 70.0) / 5.0)
        w = jt.Record(time=rec.time[k], acc=rec.acc[k], position=rec.position[k] - shift)
        exp = Experiment.from_record(w, track=model["track"], modes=model["modes"],
                                     dt=model["dt"])
        t0 = time.perf_counter()
        fit(exp, CosineProfile(exp.coverage), progress=None)
        seconds.append(time.perf_counter() - t0)
    per_km = 1000.0 / (stride / n_window * (rec.position[n_window] - rec.position[0]))
    return float(np.mean(seconds[1:])) * per_km, seconds


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", choices=("paper", "coarse"), default="paper")
    ap.add_argument("--records", type=int, default=3)
    ap.add_argument("--null", type=int, default=40)
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--km", type=int, default=1,
                    help="km per record (three settlements per km); the process's memory "
                         "mappings are printed after each detection fit")
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    jax.monitoring.register_event_duration_secs_listener(_on_event)
    track = jt.Track(n_slabs=sc.SCAN_SLABS)
    modes, dt = model_resolution(track, args.resolution)
    seg_modes, _ = model_resolution(jt.Track(), args.resolution)
    synth_model = {"modes": seg_modes, "dt": dt}
    print(f"resolution {args.resolution}: dt {dt:g} s; scan segment {track.length:g} m")
    line_cost({"modes": seg_modes, "dt": dt, "resolution": args.resolution})

    rng = np.random.default_rng(0)
    rows, rates, compile_share, leftovers, thresholds = [], [], [], [], []
    for i in range(args.records):
        truth = _truths(rng, args.km)
        t0 = time.perf_counter()
        rec = _record(jax.random.PRNGKey(100 + i), jt.SettlementSum(truth), synth_model,
                      args.km)
        t_synth = time.perf_counter() - t0
        before = sum(_COMPILE)
        t0 = time.perf_counter()
        maps = []

        def count_maps(line, maps=maps, t0=t0):
            if line.startswith("scan fits:"):  # one per detection fit
                maps.append(_map_count())
                print(f"  fit {len(maps)}: {time.perf_counter() - t0:.0f} s into the scan, "
                      f"{maps[-1]} memory mappings", flush=True)

        res = sc.scan(rec, track=track, modes=modes, dt=dt, key=jax.random.PRNGKey(i),
                      progress=count_maps)
        seconds = time.perf_counter() - t0
        if len(maps) > 3:
            print(f"  memory mappings after fit 3: {maps[2]}, after the last ({len(maps)}): "
                  f"{maps[-1]} ({(maps[-1] - maps[2]) / (len(maps) - 3):+.0f} per fit)")
        km = res.info["length_km"]
        thresholds.append(res.threshold)
        rates.append(km / seconds * 60.0)
        compile_share.append((sum(_COMPILE) - before) / seconds)
        print(f"record {i}: synthesised in {t_synth:.1f} s; scanned {km:.3f} km in {seconds:.1f} s "
              f"({rates[-1]:.2f} km/min, compiling {100 * compile_share[-1]:.0f} %), "
              f"{len(res.detections)} detection(s), threshold LR {res.threshold:.3g}")
        found = list(res.detections)
        for s in truth:
            near = [d for d in found if abs(d["centre_m"] - float(s.centre)) < 5.0]
            if not near:
                rows.append((i, s, None))
                print(f"  MISSED {1e3 * float(s.amplitude):.2f} mm / {float(s.wavelength):.2f} m "
                      f"at {float(s.centre):.1f} m")
                continue
            d = near[0]
            found.remove(d)
            rows.append((i, s, d))
            ea = d["amplitude_mm"] / (1e3 * float(s.amplitude)) - 1.0
            ew = d["wavelength_m"] / float(s.wavelength) - 1.0
            ec = d["centre_m"] - float(s.centre)
            ok = abs(ea) <= 0.15 and abs(ew) <= 0.15 and abs(ec) <= 1.0
            print(f"  {'ok  ' if ok else 'OFF '} truth {1e3 * float(s.amplitude):5.2f} mm "
                  f"{float(s.wavelength):5.2f} m {float(s.centre):7.1f} m | found "
                  f"{d['amplitude_mm']:5.2f} +- {d.get('amplitude_mm_std', math.nan):.2f} mm "
                  f"{d['wavelength_m']:5.2f} +- {d.get('wavelength_m_std', math.nan):.2f} m "
                  f"{d['centre_m']:7.1f} +- {d.get('centre_m_std', math.nan):.2f} m | amplitude "
                  f"{100 * ea:+.0f} %, wavelength {100 * ew:+.0f} %, centre {ec:+.2f} m")
        for d in found:
            print(f"  FALSE detection at {d['centre_m']:.1f} m: {d['amplitude_mm']:.2f} mm, "
                  f"{d['wavelength_m']:.2f} m, LR {d['statistic']:.3g}, false-alarm probability "
                  f"{d['false_alarm_probability']:.3g}")
        leftovers.extend(_leftovers(res, found, truth))
    if rows:
        hit = [r for r in rows if r[2] is not None]
        ok = [r for r in hit
              if abs(r[2]["amplitude_mm"] / (1e3 * float(r[1].amplitude)) - 1) <= 0.15
              and abs(r[2]["wavelength_m"] / float(r[1].wavelength) - 1) <= 0.15
              and abs(r[2]["centre_m"] - float(r[1].centre)) <= 1.0]
        print(f"settlements found {len(hit)}/{len(rows)}; within the tolerances {len(ok)}/"
              f"{len(rows)}")
        if leftovers:
            left = np.array([q[0] for q in leftovers])
            print(f"leftovers (the highest peak within a window's reach of a true settlement's "
                  f"detection, off its place, once it was taken out): LR {left.min():.3g}-"
                  f"{left.max():.3g} (median {np.median(left):.3g}; thresholds "
                  f"{min(thresholds):.3g}-{max(thresholds):.3g}); "
                  f"{sum(q[0] > q[1] for q in leftovers)} of {left.size} past what detection.same "
                  f"merges; peaks above the threshold near a detection: "
                  f"{sum(len(q[2]) for q in leftovers)} (merged or false)")
        print(f"scan rate: {np.median(rates):.2f} km/min (median of {len(rates)}; first "
              f"{rates[0]:.2f}, compiling {100 * compile_share[0]:.0f} % of it; later "
              f"compiling {100 * np.mean(compile_share[1:] or [0.0]):.0f} %); peak RSS "
              f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
        if not args.no_baseline:
            n = res.info["window_samples"]
            per_km, secs = baseline_per_window(rec, {"track": track, "modes": modes, "dt": dt},
                                               n, n // 2)
            scan_s = 60.0 / np.median(rates)
            print(f"baseline (a full fit per window, {n // 2} samples apart; windows fitted in "
                  f"{secs[0]:.1f} s, then {secs[1]:.1f} s): {per_km:.0f} s per km; scan "
                  f"{scan_s:.0f} s per km: ratio {scan_s / per_km:.3f}")

    if args.null:
        count, km_total = 0, 0.0
        for j in range(args.null):
            rec = _record(jax.random.PRNGKey(1000 + j), jt.UniformSettlement(0.0), synth_model)
            res = sc.scan(rec, track=track, modes=modes, dt=dt, key=jax.random.PRNGKey(500 + j),
                          fit_detections=False, progress=None)
            count += len(res.detections)
            km_total += res.info["length_km"]
        lo = 0.5 * _chi2_quantile(0.025, 2 * count) if count else 0.0
        hi = 0.5 * _chi2_quantile(0.975, 2 * count + 2)
        print(f"false alarms: {count} over {km_total:.1f} km of settlement-free line, "
              f"{count / km_total:.3f} per km (95 % interval {lo / km_total:.3f}-"
              f"{hi / km_total:.3f}); asked for {sc.DEFAULT_FALSE_ALARM_RATE:g} per km")


def _chi2_quantile(p, k):
    """Wilson-Hilferty approximation (enough for a Poisson interval's ends)."""
    z = math.sqrt(2.0) * _erfinv(2.0 * p - 1.0)
    return k * (1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3


def _erfinv(y):
    lo, hi = -6.0, 6.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if math.erf(mid) < y else (lo, mid)
    return 0.5 * (lo + hi)


if __name__ == "__main__":
    main()
