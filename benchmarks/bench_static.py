"""Static solve: compile time, solve time, and the ratio against plain numpy, in one run.

    python benchmarks/bench_static.py [--repeat 20]

Prints ratios measured in this run (numpy time / jaxtrack time), the
compile time, and peak memory (process max RSS and XLA's own estimate).
"""

import argparse
import pathlib
import resource
import statistics
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxtrack as jt  # noqa: E402
from jaxtrack.static import _solve  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _numpy_static import solve_static_numpy  # noqa: E402


def timed(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    track, s = jt.Track(), jt.CosineSettlement(0.010, 10.0, 70.0)
    contact = jt.ExactContact()
    empty = jnp.zeros((0,))
    ok = jnp.asarray(True)  # the inputs' validity flag (they are concrete and valid here)

    t0 = time.perf_counter()
    lowered = _solve.lower(track, s, contact, empty, empty, ok, max_iter=100, tol=1e-10)
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()

    def ours():
        return compiled(track, s, contact, empty, empty, ok, tol=1e-10).z_base.block_until_ready()

    ours()
    t_ours = timed(ours, args.repeat)
    z_np, it_np = solve_static_numpy(track, lambda x: np.asarray(s(x)))
    t_np = timed(lambda: solve_static_numpy(track, lambda x: np.asarray(s(x))), max(3, args.repeat // 4))
    diff = float(np.max(np.abs(np.asarray(ours()) - z_np)))

    grad_fn = jax.jit(jax.grad(lambda a: jnp.max(jt.solve_static(
        track, jt.CosineSettlement(a, 10.0, 70.0)).subgrade_force)))
    t0 = time.perf_counter()
    grad_fn(0.01).block_until_ready()
    grad_compile_s = time.perf_counter() - t0
    t_grad = timed(lambda: grad_fn(0.01).block_until_ready(), args.repeat)

    print(f"device: {jax.devices()[0].device_kind}, float64, {jax.device_count()} device(s)")
    print(f"static solve, {track.geometry.x_base.size} subgrade nodes, {it_np} contact iterations")
    print(f"  compile                 {compile_s:8.3f} s")
    print(f"  jaxtrack solve          {1e3 * t_ours:8.2f} ms   (median of {args.repeat})")
    print(f"  numpy, same algorithm   {1e3 * t_np:8.2f} ms")
    print(f"  ratio numpy / jaxtrack  {t_np / t_ours:8.2f}x   (max |dz| between them {diff:.1e} m)")
    print(f"  grad (max subgrade force w.r.t. amplitude)  {1e3 * t_grad:8.2f} ms "
          f"= {t_grad / t_ours:.2f}x a solve; compile {grad_compile_s:.2f} s")
    if mem is not None:
        print(f"  XLA temp buffers        {mem.temp_size_in_bytes / 2**20:8.1f} MiB")
    print(f"  peak RSS of this process {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:7.0f} MiB")


if __name__ == "__main__":
    main()
