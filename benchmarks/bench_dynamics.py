"""Default dynamic run: compile time, forward time, steps per second, and the ratio
against the same modal + Zhai algorithm in plain numpy, measured in one run.

    python benchmarks/bench_dynamics.py [--numpy-steps 2000]

The numpy baseline reuses the model's assembled matrices (same modes, same
spring laws, same integrator) and loops over steps in Python; it is timed
over --numpy-steps steps and compared per step. Also prints peak memory.
XLA's CPU runtime is sensitive to threading for scans of small kernels:
the run is repeated with Eigen's multithreading off, as the CLI sets it.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time

FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def measure(numpy_steps):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import jaxtrack as jt
    from jaxtrack.dynamics import _initial_state, _Model, _run

    track, vehicle, s = jt.Track(), jt.Vehicle(), jt.CosineSettlement()
    modes = jt.ModeCounts.for_track(track)
    scenario = jt.Scenario(track, vehicle, s, speed=jnp.asarray(300 / 3.6), x0=jnp.asarray(32.5),
                           hertz=jt.Hertz.worn())
    kw = dict(modes=modes, dt=1e-4, n_blocks=500, block=20, checkpoint="step")
    t0 = time.perf_counter()
    X0, init_result = _initial_state(scenario, modes=modes)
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
    # the whole plain call: initial state, time-step check and run
    jt.simulate(jt.Scenario(track, vehicle, s)).wheel_force.block_until_ready()
    t0 = time.perf_counter()
    jt.simulate(jt.Scenario(track, vehicle, s)).wheel_force.block_until_ready()
    end_to_end = time.perf_counter() - t0

    # numpy: same model, same step
    m = _Model(scenario, modes, 1e-4)
    X = np.asarray(_initial_state(scenario, modes=modes)[0])
    tm = m.tm
    P = {k: np.asarray(getattr(tm, k)) for k in ("Phi_r", "Phi_b", "Xs", "w2_r", "w2_s", "w2_b",
                                                   "grav_r", "grav_s", "grav_b")}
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
        zr = np.stack([X[:a], V[:a]]) @ P["Phi_r"].T
        zs = np.stack([X[a:b].reshape(n, ns), V[a:b].reshape(n, ns)]) @ P["Xs"].T
        zb = np.stack([X[b:c], V[b:c]]) @ P["Phi_b"].T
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
        Ar = P["grav_r"] - f1 @ P["Phi_r"] + p @ sh - P["w2_r"] * X[:a]
        As = (P["grav_s"] + f1.reshape(n, -1) @ P["Xs"][fl] - f2 @ P["Xs"]
              - P["w2_s"] * X[a:b].reshape(n, ns))
        on_base = np.zeros(zb.shape[1])
        np.add.at(on_base, sbn, f2.ravel())
        Ab = P["grav_b"] + (on_base - f3) @ P["Phi_b"] - P["w2_b"] * X[b:c]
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
    return dict(compile=compile_s, fwd=fwd, end_to_end=end_to_end, steps=int(n_steps), per_step_np=t_np,
                temp=None if mem is None else int(mem.temp_size_in_bytes),
                rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, diff=diff)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--numpy-steps", type=int, default=2000)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        res = measure(args.numpy_steps)
        print(json.dumps(res))
        return
    import jax

    print(f"device: {jax.devices()[0].device_kind}, float64; default run: 10-DOF car, "
          "240 rail / 8 per slab / 120 base modes, dt = 1e-4 s")
    for label, flags in (("XLA default threading", os.environ.get("XLA_FLAGS", "")),
                         ("Eigen single-threaded", FLAGS)):
        env = dict(os.environ, XLA_FLAGS=flags)
        out = subprocess.run([sys.executable, __file__, "--child", "--numpy-steps",
                              str(args.numpy_steps)], env=env, capture_output=True, text=True,
                             check=True).stdout.strip().splitlines()[-1]
        r = json.loads(out)
        per_step = r["fwd"] / r["steps"]
        print(f"[{label}]")
        print(f"  compile                 {r['compile']:8.2f} s")
        print(f"  forward, {r['steps']} steps    {r['fwd']:8.3f} s   ({r['steps'] / r['fwd']:,.0f} steps/s)")
        print(f"  simulate() end to end   {r['end_to_end']:8.3f} s   (+ initial state and dt check)")
        print(f"  numpy, same algorithm   {1e6 * r['per_step_np']:8.1f} us/step over {args.numpy_steps} steps")
        print(f"  ratio numpy / jaxtrack  {r['per_step_np'] / per_step:8.1f}x per step "
              f"(wheel forces agree to {r['diff']:.1e} N at step {args.numpy_steps})")
        if r["temp"] is not None:
            print(f"  XLA temp buffers        {r['temp'] / 2**20:8.1f} MiB")
        print(f"  peak RSS                {r['rss']:8.0f} MiB")


if __name__ == "__main__":
    main()
