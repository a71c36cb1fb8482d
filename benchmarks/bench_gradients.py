"""Gradient of a whole default run (10 000 steps) against the forward run, in one run.

    python benchmarks/bench_gradients.py

For each reverse-mode strategy (``checkpoint`` = "step", "nested", None) and
for forward mode with 1 and 5 parameters: time after compilation, its ratio
to the forward run measured in the same process, compile time, XLA's
temporary-buffer estimate and the process's peak RSS (each variant in its
own process, so RSS is its own).
"""

import json
import resource
import subprocess
import sys
import time


def child(mode):
    import dataclasses

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import jaxtrack as jt
    from jaxtrack import metrics

    track, vehicle = jt.Track(), jt.Vehicle()
    ck = {"grad-step": "step", "grad-nested": "nested", "grad-none": None}.get(mode, "step")

    def metric(p):  # amplitude, wavelength, centre, subgrade modulus, speed
        tr = dataclasses.replace(track, subgrade_modulus=p[3])
        r = jt.simulate(jt.Scenario(tr, vehicle, jt.CosineSettlement(p[0], p[1], p[2]),
                                    speed=p[4], contact=jt.SmoothContact(1e-6)),
                        duration=1.0, checkpoint=ck)
        return metrics.peak_wheel_force(r, smooth=True)

    p0 = jnp.array([0.010, 10.0, 70.0, 1.9e8, 300 / 3.6])
    fwd = jax.jit(metric)
    if mode == "grad-step" or mode.startswith("grad"):
        fn = jax.jit(jax.grad(metric))
    elif mode == "jvp-1":
        fn = jax.jit(lambda p: jax.jvp(metric, (p,), (jnp.eye(5)[0],))[1])
    else:  # jacfwd over all 5
        fn = jax.jit(jax.jacfwd(metric))

    def once(f):
        t0 = time.perf_counter()
        f(p0).block_until_ready()
        return time.perf_counter() - t0

    t0 = time.perf_counter()
    mem = fn.lower(p0).compile().memory_analysis()
    compile_s = time.perf_counter() - t0
    once(fwd), once(fn)
    # alternating, best of each: this shared machine's speed drifts over minutes
    rounds = [(once(fwd), once(fn)) for _ in range(3)]
    t_fwd, t_fn = (min(r[i] for r in rounds) for i in (0, 1))
    print(json.dumps(dict(mode=mode, fwd=t_fwd, t=t_fn, compile=compile_s,
                          temp=None if mem is None else mem.temp_size_in_bytes,
                          rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)))


def main():
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        child(sys.argv[2])
        return
    print("metric: smooth peak wheel force of the default 1.0 s run (10 000 steps), "
          "smooth contact 1 um; float64 CPU")
    print(f"{'mode':14s} {'time s':>8s} {'x forward':>10s} {'compile s':>10s} "
          f"{'XLA temp MiB':>13s} {'peak RSS MiB':>13s}")
    for mode in ("grad-step", "grad-nested", "grad-none", "jvp-1", "jacfwd-5"):
        out = subprocess.run([sys.executable, __file__, "--child", mode], capture_output=True,
                             text=True, check=True).stdout.strip().splitlines()[-1]
        r = json.loads(out)
        temp = "-" if r["temp"] is None else f"{r['temp'] / 2**20:.0f}"
        print(f"{mode:14s} {r['t']:8.2f} {r['t'] / r['fwd']:10.2f} {r['compile']:10.1f} "
              f"{temp:>13s} {r['rss']:13.0f}")


if __name__ == "__main__":
    main()
