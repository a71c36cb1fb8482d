"""Default dynamic run: compile time, forward time, steps per second, and two ratios
measured in one run: against the same code at an earlier commit (the baseline), and
against the same modal + Zhai algorithm in plain numpy.

    python benchmarks/bench_dynamics.py [--numpy-steps 2000] [--baseline REV] [--pairs 3]
                                        [--kernels]

The baseline is the package as it was at ``--baseline`` (default: the commit before
the step was sped up), exported with ``git archive`` into a temporary directory and
timed in its own process, the same way; ``--baseline ''`` skips it. This shared
machine's speed drifts by +-20 % over minutes, so the two are timed in ``--pairs``
alternating pairs of processes: the ratio printed is of each one's best run, with
the range of the pairs' own ratios beside it. The numpy
baseline reuses the model's assembled matrices (same modes, same spring laws, same
integrator) and loops over steps in Python; it is timed over --numpy-steps steps and
compared per step. A user's repeated plain ``simulate()`` (initial state, time-step
check, run) is timed against the compiled run, alternated, best and median of
``REPEATS``. Also prints peak memory. XLA's CPU runtime is sensitive to
threading for scans of small kernels: the run is repeated with Eigen's
multithreading off.

``--kernels`` times the per-step kernels that the step's design rests on, each
alone inside a 20 000-step scan (the matrices are arguments, as in the model):
a (2, 240) @ (240, 240) product with the matrix stored as read and transposed;
the 4 x 240 wheel sines directly and by angle addition; the rail's forward and
transposed sine products dense and in mirrored halves.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time

from _baseline import run_at

FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
# the last commit before the step was sped up (stored shape matrices, angle-addition
# wheel sines, mirrored sine halves)
BASELINE = "07676fe"
REPEATS = 7  # plain simulate() calls, each after a compiled run


def measure(numpy_steps):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import jaxtrack as jt
    from jaxtrack.dynamics import Model, _run, initial_state

    track, vehicle, s = jt.Track(), jt.Vehicle(), jt.CosineSettlement()
    modes = jt.ModeCounts.for_track(track)
    scenario = jt.Scenario(track, vehicle, s, speed=jnp.asarray(300 / 3.6), x0=jnp.asarray(32.5),
                           hertz=jt.Hertz.worn())
    kw = dict(modes=modes, dt=1e-4, n_blocks=500, block=20, checkpoint="step")
    t0 = time.perf_counter()
    X0, init_result = initial_state(scenario, modes=modes)
    compiled = _run.lower(scenario, X0, init_result, **kw).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    compiled(scenario, X0, init_result).wheel_force.block_until_ready()
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        r = compiled(scenario, X0, init_result)
        r.wheel_force.block_until_ready()
        times.append(time.perf_counter() - t0)
    fwd = min(times)
    n_steps = r.t.size
    # a user's repeated plain call (initial state, time-step check, run) against the
    # compiled run, alternated so that the machine's drift falls on both alike
    plain = jt.Scenario(track, vehicle, s)
    jt.simulate(plain).wheel_force.block_until_ready()
    calls, runs = [], []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        compiled(scenario, X0, init_result).wheel_force.block_until_ready()
        runs.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        jt.simulate(plain).wheel_force.block_until_ready()
        calls.append(time.perf_counter() - t0)
    end_to_end = min(calls)

    res = dict(compile=compile_s, fwd=fwd, end_to_end=end_to_end, steps=int(n_steps),
               repeated=[min(calls) / min(runs), float(np.median(calls) / np.median(runs))],
               temp=None if mem is None else int(mem.temp_size_in_bytes),
               wheel_force=np.asarray(r.wheel_force)[::500].tolist())
    if numpy_steps == 0:
        res["rss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        return res

    # numpy: same model, same step
    m = Model(scenario, modes, 1e-4)
    X = np.asarray(initial_state(scenario, modes=modes)[0])
    tm = m.tm
    P = {k: np.asarray(getattr(tm, k)) for k in ("rail_modes", "Xs", "w2_r", "w2_s", "w2_b",
                                                   "grav_r", "grav_s", "grav_b")}
    P["base_modes"] = np.asarray(tm.contact_shapes).T
    P.update(z0=np.asarray(m.z0), offsets=np.asarray(m.offsets))
    k1, c1 = float(track.fastener_stiffness), float(track.fastener_damping)
    k2, c2 = float(track.mortar_stiffness), float(track.mortar_damping)
    k3, c3 = float(track.subgrade_stiffness), float(track.subgrade_damping)
    G = float(m.hertz.G)
    nr, ns, nb, n = tm.nr, tm.ns, tm.nb, tm.n
    fl, sbn = tm.fast_local, track.geometry.slab_base_node
    L, x_start, v = track.length, track.x_start, 300 / 3.6
    norm = float(tm.rail_norm)
    veh_g, veh_M = np.asarray(m.veh_gravity), np.asarray(m.veh_matrix)

    def accel(X, V, i):
        a, b = nr, nr + n * ns
        c = b + nb
        zr = np.stack([X[:a], V[:a]]) @ P["rail_modes"]
        zs = np.stack([X[a:b].reshape(n, ns), V[a:b].reshape(n, ns)]) @ P["Xs"].T
        zb = np.stack([X[b:c], V[b:c]]) @ P["base_modes"]
        d1 = zr - zs[:, :, fl].reshape(2, -1)
        f1 = k1 * d1[0] + c1 * d1[1]
        d2 = zs - zb[:, sbn].reshape(zs.shape)
        f2 = k2 * d2[0] + c2 * d2[1]
        gap = zb[0] - P["z0"]
        on = gap > 0
        f3 = np.where(on, k3 * gap + c3 * zb[1], 0.0)
        xw = 32.5 + P["offsets"] + v * i * 1e-4
        sh = np.sqrt(2.0) * np.sin(np.pi * np.arange(1, nr + 1) * (xw - x_start)[:, None] / L) * norm
        delta = X[c + 6:c + 10] - sh @ X[:a]
        p = np.where(delta > 0, (np.maximum(delta, 0) / G) ** 1.5, 0.0)
        Ar = P["grav_r"] - P["rail_modes"] @ f1 + p @ sh - P["w2_r"] * X[:a]
        As = (P["grav_s"] + f1.reshape(n, -1) @ P["Xs"][fl] - f2 @ P["Xs"]
              - P["w2_s"] * X[a:b].reshape(n, ns))
        on_base = np.zeros(zb.shape[1])
        np.add.at(on_base, sbn, f2.ravel())
        Ab = P["grav_b"] + P["base_modes"] @ (on_base - f3) - P["w2_b"] * X[b:c]
        return np.concatenate([Ar, As.ravel(), Ab, veh_g + veh_M @ np.concatenate([X[c:], V[c:], p])]), p

    V = np.zeros_like(X)
    A_prev, _ = accel(X, V, 0)
    t0 = time.perf_counter()
    for i in range(numpy_steps):
        A, p_last = accel(X, V, i)
        X, V, A_prev = (X + 1e-4 * V + 1e-8 * (A - 0.5 * A_prev),
                        V + 1e-4 * (1.5 * A - 0.5 * A_prev), A)
    t_np = (time.perf_counter() - t0) / numpy_steps
    # same algorithm, same numbers: the wheel forces of the last numpy step vs the saved series
    diff = float(np.max(np.abs(p_last - np.asarray(r.wheel_force)[numpy_steps - 1])))
    res.update(per_step_np=t_np, diff=diff,
               rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return res


def kernels():
    """Per-step kernel timings (us) that the step's design rests on."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from jaxtrack.modal import MirroredSines, _sin_multiples

    def per_step(f, x, *args, n=20000):
        run = jax.jit(lambda x, *a: jax.lax.scan(lambda c, _: (f(c, *a), None), x, None,
                                                 length=n)[0])
        run(x, *args).block_until_ready()
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            run(x, *args).block_until_ready()
            best = min(best, time.perf_counter() - t0)
        return 1e6 * best / n

    rng = np.random.default_rng(0)
    M = jnp.asarray(rng.standard_normal((240, 240)) / 20)  # (modes, points)
    x2 = jnp.asarray(rng.standard_normal((2, 240)))
    out = {}
    out["stored"] = per_step(lambda x, M: 0.5 * x + 1e-3 * (x @ M), x2, M)
    out["transposed"] = per_step(lambda x, M: 0.5 * x + 1e-3 * (x @ M.T), x2, M)
    k = jnp.arange(1, 241)
    q = jnp.asarray(rng.standard_normal(240))
    xw = jnp.asarray([0.1, 0.2, 0.3, 0.4])
    out["sines_direct"] = per_step(lambda x, q: x + 1e-9 * (jnp.sin(x[:, None] * k) @ q), xw, q)
    out["sines_multiples"] = per_step(lambda x, q: x + 1e-9 * (_sin_multiples(x, 240) @ q), xw, q)
    s = 0.625 * (np.arange(240) + 0.5)
    ms = MirroredSines.at(s, 150.0, 240)
    dense = jnp.asarray(ms.dense())

    def fwd_back_dense(x, D):
        f = jnp.array([0.3, 0.1]) @ (x @ D)
        return 0.5 * x + 1e-3 * (D @ f)

    def fwd_back_halves(x, H):
        f = ms.synthesise(H, x)
        f = 0.3 * f[0] + 0.1 * f[1]
        return 0.5 * x + 1e-3 * ms.project(H, f)

    out["dense"] = per_step(fwd_back_dense, x2, dense)
    out["halves"] = per_step(fwd_back_halves, x2, jnp.asarray(ms.halves))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--numpy-steps", type=int, default=2000)
    ap.add_argument("--baseline", default=BASELINE,
                    help="git revision to compare with ('' skips it; default %(default)s)")
    ap.add_argument("--pairs", type=int, default=3,
                    help="alternating (this tree, baseline) process pairs (default %(default)s)")
    ap.add_argument("--kernels", action="store_true", help="time the step's kernels alone")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        res = measure(args.numpy_steps)
        print(json.dumps(res))
        return
    if args.kernels:
        us = kernels()
        print("per-step kernels, each alone in a 20 000-step scan (us per step):")
        print(f"  (2, 240) @ (240, 240), matrix stored as read {us['stored']:6.2f}; "
              f"transposed {us['transposed']:6.2f} ({us['transposed'] / us['stored']:.1f}x)")
        print(f"  4 x 240 wheel sines + product: angle addition {us['sines_multiples']:6.2f}; "
              f"direct {us['sines_direct']:6.2f} ({us['sines_direct'] / us['sines_multiples']:.1f}x)")
        print(f"  rail sines forward + transposed: mirrored halves {us['halves']:6.2f}; "
              f"dense {us['dense']:6.2f} ({us['dense'] / us['halves']:.1f}x)")
        return
    import jax

    print(f"device: {jax.devices()[0].device_kind}, float64; default run: 10-DOF car, "
          "240 rail / 8 per slab / 120 base modes, dt = 1e-4 s")
    for label, flags in (("XLA default threading", os.environ.get("XLA_FLAGS", "")),
                         ("Eigen single-threaded", FLAGS)):
        env = dict(os.environ, XLA_FLAGS=flags)
        runs, bases = [], []
        for k in range(max(args.pairs, 1)):
            # numpy (slow) once; the later processes time the compiled run only
            steps = args.numpy_steps if k == 0 else 0
            out = subprocess.run([sys.executable, __file__, "--child", "--numpy-steps",
                                  str(steps)], env=env, capture_output=True, text=True,
                                 check=True).stdout.strip().splitlines()[-1]
            runs.append(json.loads(out))
            if args.baseline:
                bases.append(run_at(args.baseline, __file__, ["--child", "--numpy-steps", "0"],
                                    env))
        r = dict(runs[0], fwd=min(x["fwd"] for x in runs))
        per_step = runs[0]["fwd"] / r["steps"]  # numpy was timed in that process
        print(f"[{label}]")
        if args.baseline:
            if bases[0] is None:
                print(f"  baseline {args.baseline}: not available (needs this git checkout)")
            else:
                b = bases[0]
                best = min(x["fwd"] for x in bases)
                pairs = [x["fwd"] / y["fwd"] for x, y in zip(bases, runs)]
                diff = max(abs(x - y) for row_a, row_b in zip(b["wheel_force"], r["wheel_force"])
                           for x, y in zip(row_a, row_b))
                print(f"  baseline {args.baseline}: forward {best:8.3f} s, compile "
                      f"{b['compile']:.2f} s; this tree is {best / r['fwd']:.2f}x faster "
                      f"(best of each; {len(pairs)} alternating pairs {min(pairs):.2f}-"
                      f"{max(pairs):.2f}x; wheel forces agree to {diff:.1e} N)")
        print(f"  compile                 {r['compile']:8.2f} s")
        print(f"  forward, {r['steps']} steps    {r['fwd']:8.3f} s   ({r['steps'] / r['fwd']:,.0f} steps/s)")
        print(f"  simulate() end to end   {r['end_to_end']:8.3f} s   (+ initial state and dt check)")
        best, median = runs[0]["repeated"]
        print(f"  repeated simulate()     {best:8.2f}x the compiled run (best of {REPEATS}; "
              f"median {median:.2f}x)")
        if "per_step_np" in r:
            print(f"  numpy, same algorithm   {1e6 * r['per_step_np']:8.1f} us/step over "
                  f"{args.numpy_steps} steps")
            print(f"  ratio numpy / jaxtrack  {r['per_step_np'] / per_step:8.1f}x per step "
                  f"(wheel forces agree to {r['diff']:.1e} N at step {args.numpy_steps})")
        if r["temp"] is not None:
            print(f"  XLA temp buffers        {r['temp'] / 2**20:8.1f} MiB")
        print(f"  peak RSS                {r['rss']:8.0f} MiB")


if __name__ == "__main__":
    main()
