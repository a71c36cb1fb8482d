"""Memory mappings per detection fit, and the crash they led to: a reproducer.

    python benchmarks/bench_map_count.py [--fits 6] [--loops 2] [--headroom 6000]
                                         [--baseline REV]

XLA's CPU compiler keeps each compiled program's machine code in memory mappings of
its own (on this jaxlib, some 1 000 for a fit's Jacobian program), for as long as the
program is cached. When a process reaches the kernel's limit, ``vm.max_map_count``
(65 530 here), the next compilation fails with ``LLVM compilation error: Cannot
allocate memory`` and the process dies with SIGSEGV: what a 9.3 km ``jaxtrack scan``
did after 28 detection fits, each of which compiled its own programs because the fit
window (``CosineProfile.window``) was a static argument.

Each loop runs, in a child process, ``--fits`` least-squares fits over windows of the
same length at different places on one record (as a scan's detections are), and prints
the process's mapping count after each. With ``--headroom H`` the child first takes the
count to H below the limit with mappings of its own (alternate pages of one anonymous
region made read-only), so a process that compiles per fit reaches the limit within a
few fits. The table: per loop, the mapping count after each fit, and how the child
ended. ``--baseline REV`` runs the same loops against the package at commit REV
(``git archive``, as the other benchmarks): before the fix it crashes, after it the
count is flat after the first fit.
"""

import argparse
import ctypes
import json
import mmap
import os
import subprocess
import sys
import tempfile

from _baseline import export


def _map_count():
    with open("/proc/self/maps") as fh:
        return sum(1 for _ in fh)


def _fill_to(headroom):
    """Raise this process's mapping count to ``headroom`` below the kernel's limit."""
    limit = int(open("/proc/sys/vm/max_map_count").read())
    libc = ctypes.CDLL(None, use_errno=True)
    libc.mmap.restype = ctypes.c_void_p
    libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int,
                          ctypes.c_int, ctypes.c_long]
    libc.mprotect.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    pairs = max(0, (limit - headroom - _map_count()) // 2)
    page = mmap.PAGESIZE
    base = libc.mmap(None, 2 * pairs * page, mmap.PROT_READ | mmap.PROT_WRITE,
                     mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS, -1, 0)
    for i in range(pairs):  # a read-only page between writable ones: two mappings a pair
        libc.mprotect(ctypes.c_void_p(base + 2 * i * page), page, mmap.PROT_READ)
    return limit


def child(fits, headroom):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jaxtrack as jt
    from jaxtrack.resolution import model_resolution

    track = jt.Track()
    modes, dt = model_resolution(track, "coarse")
    rec = jt.synthesize(jt.CosineSettlement(0.008, 10.0, 70.0), speed=300 / 3.6, x0=40.0,
                        duration=0.8, noise=0.05, key=jax.random.PRNGKey(0), track=track,
                        modes=modes, dt=dt)
    exp = jt.Experiment.from_record(rec, track=track, modes=modes, dt=dt)
    lo, hi = exp.coverage
    limit = _fill_to(headroom) if headroom else None
    print(json.dumps({"limit": limit, "start": _map_count()}), flush=True)
    for k in range(fits):
        d = 0.1 * k  # windows of one length at different places, as a scan's detections
        profile = jt.CosineProfile((lo + d, hi - 1.0 + d))
        jt.fit(exp, profile, noise="white", start=[0.008, 10.0, 70.0], max_iter=2,
               progress=None)
        print(json.dumps({"fit": k + 1, "maps": _map_count()}), flush=True)


def loop(fits, headroom, pythonpath=None):
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child",
                          "--fits", str(fits), "--headroom", str(headroom)],
                         env=env, cwd=pythonpath or None, capture_output=True, text=True)
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    counts = [r["maps"] for r in rows if "fit" in r]
    ended = "ok" if out.returncode == 0 else (
        f"signal {-out.returncode}" if out.returncode < 0 else f"exit {out.returncode}")
    llvm = "Cannot allocate memory" in out.stderr
    return {"start": rows[0]["start"] if rows else None, "counts": counts, "ended": ended,
            "llvm_enomem": llvm}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--fits", type=int, default=6)
    ap.add_argument("--loops", type=int, default=2)
    ap.add_argument("--headroom", type=int, default=6000,
                    help="mappings left below vm.max_map_count before the fits (0: none)")
    ap.add_argument("--baseline", default="", help="also run against the package at REV")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.fits, args.headroom)
    trees = [("this tree", None)]
    tmp = None
    if args.baseline:
        tmp = tempfile.TemporaryDirectory()
        if export(args.baseline, tmp.name):
            trees.append((args.baseline, tmp.name))
    print(f"{args.fits} fits per loop, {args.loops} loop(s), headroom {args.headroom} "
          "mappings below vm.max_map_count")
    for name, path in trees:
        crashed = 0
        for i in range(args.loops):
            r = loop(args.fits, args.headroom, path)
            crashed += r["ended"] != "ok"
            steps = [b - a for a, b in zip(r["counts"], r["counts"][1:])]
            print(f"{name:>10} loop {i + 1}: maps at start {r['start']}, after each fit "
                  f"{r['counts']}, growth per fit after the first {steps}; {r['ended']}"
                  f"{' (LLVM: Cannot allocate memory)' if r['llvm_enomem'] else ''}",
                  flush=True)
        print(f"{name:>10}: crashed {crashed} of {args.loops} loops")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
