"""Sweep throughput: per-case time against batch size and against a Python loop of single
runs, measured in one run, then scaling over forced host devices (subprocesses).

    python benchmarks/bench_sweep.py [--steps 10000]

Cases are the default run (1.0 s at dt = 1e-4: 10 000 steps) over a grid of
amplitudes; every time is after compilation (compile times printed apart).
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time


def measure(batches, steps, loop_cases):
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import jaxtrack as jt
    from jaxtrack.sweep import sweep

    duration = steps * 1e-4
    out = {"devices": jax.device_count()}
    # a Python loop of single simulate() calls (each: initial state, dt check, run)
    track = jt.Track()
    jt.simulate(jt.Scenario(track, settlement=jt.CosineSettlement(0.01, 10.0, 70.0)),
                duration=duration)
    t0 = time.perf_counter()
    for a in np.linspace(0.005, 0.02, loop_cases):
        jt.simulate(jt.Scenario(track, settlement=jt.CosineSettlement(float(a), 10.0, 70.0)),
                    duration=duration).wheel_force.block_until_ready()
    out["loop_per_case"] = (time.perf_counter() - t0) / loop_cases
    for b in batches:
        amps = np.linspace(0.005, 0.02, b)
        t0 = time.perf_counter()
        sweep(amps, [10.0], chunk_size=b, duration=duration, progress=None)
        first = time.perf_counter() - t0
        r = sweep(amps, [10.0], chunk_size=b, duration=duration, progress=None)
        out[f"batch_{b}"] = {"per_case": r.seconds / b, "compile_and_first": first}
    out["rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        batches = [int(b) for b in args.child.split(",")]
        print(json.dumps(measure(batches, args.steps, loop_cases=4)))
        return
    def run(devices, batches):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
        out = subprocess.run([sys.executable, __file__, "--child", ",".join(map(str, batches)),
                              "--steps", str(args.steps)], env=env, capture_output=True,
                             text=True, check=True).stdout.strip().splitlines()[-1]
        return json.loads(out)

    r = run(1, [1, 4, 16, 32])
    loop = r["loop_per_case"]
    print(f"cases of {args.steps} steps, float64 CPU, 1 device; peak RSS {r['rss_mib']:.0f} MiB")
    print(f"  Python loop of single simulate() calls: {loop:.3f} s per case")
    print(f"  {'batch':>6s} {'s per case':>11s} {'x loop':>8s} {'compile+first s':>16s}")
    for b in (1, 4, 16, 32):
        e = r[f"batch_{b}"]
        print(f"  {b:6d} {e['per_case']:11.3f} {e['per_case'] / loop:8.3f} {e['compile_and_first']:16.1f}")
    print("forced host devices (the 2 cores are shared, so this shows that sharding works and "
          "what it costs, not a speed-up beyond the core count):")
    for d in (1, 2):
        e = run(d, [32])["batch_32"]
        print(f"  {d} device(s): batch 32, {e['per_case']:.3f} s per case")


if __name__ == "__main__":
    main()
