"""A CLI call as a whole process: without the compilation cache, cold, then warm.

    python benchmarks/bench_cli.py [--command run] [--repeat 2] [--baseline REV]

``--command fit`` first writes the default synthetic record (``jaxtrack synth
--noise 0.05``: the paper's 10 mm / 10 m settlement at 70 m, 300 km/h, paper
resolution) and fits it. ``--baseline REV`` also times the cold and warm calls
with the package as it was at commit ``REV`` (exported with ``git archive`` and
put first on ``PYTHONPATH``), in the same run, the warm calls alternating.

Each call is a fresh ``python -m jaxtrack.cli ...`` process (start-up, imports,
compilation, the runs, figures), timed from outside. Three settings:

* ``off``: ``JAXTRACK_CACHE_DIR=off``, every call compiles everything (the
  behaviour before the cache);
* ``cold``: an empty cache directory (the first call on a machine: compiles and
  stores);
* ``warm``: the same directory again (the second call: loads the compiled
  programs).

Printed: seconds per call for each, the warm/off ratio, the cache's size, and
the peak RSS of the child processes; then ``jaxtrack --help`` as a whole process
(best and median of 5; with ``--baseline``, the baseline's too, alternated).
"""

import argparse
import math
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

from _baseline import export


def call(argv, cache, out, package=None):
    env = {**os.environ, "JAXTRACK_CACHE_DIR": cache}
    if package is not None:
        env["PYTHONPATH"] = package
    t0 = time.perf_counter()
    # cwd: "python -m" puts the working directory first on sys.path, ahead of PYTHONPATH,
    # so a checkout's own jaxtrack/ there would shadow the baseline
    subprocess.run([sys.executable, "-m", "jaxtrack.cli", *argv, "--out", out], env=env,
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   cwd=os.path.dirname(out))
    return time.perf_counter() - t0


def help_seconds(package=None):
    """One ``python -m jaxtrack.cli --help`` process, timed from outside."""
    env = {**os.environ}
    if package is not None:
        env["PYTHONPATH"] = package
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "jaxtrack.cli", "--help"], env=env, check=True,
                   stdout=subprocess.DEVNULL, cwd=package or os.getcwd())
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--command", default="run", help="CLI command and its arguments, as one string")
    ap.add_argument("--repeat", type=int, default=2, help="warm calls (default 2)")
    ap.add_argument("--off", type=int, default=None,
                    help="calls with the cache off (default: as --repeat)")
    ap.add_argument("--baseline", default=None, help="also time the package at this commit")
    args = ap.parse_args()
    argv = args.command.split()
    work = tempfile.mkdtemp(prefix="bench-cli-")
    cache = os.path.join(work, "cache")
    try:
        if argv == ["fit"]:
            record = os.path.join(work, "measured.csv")
            subprocess.run([sys.executable, "-m", "jaxtrack.cli", "synth", "--noise", "0.05",
                            "--out", record], check=True, stdout=subprocess.DEVNULL,
                           env={**os.environ, "JAXTRACK_CACHE_DIR": "off"})
            argv.append(record)
        n_off = args.repeat if args.off is None else args.off
        off = [call(argv, "off", os.path.join(work, f"off{k}")) for k in range(n_off)]
        cold = call(argv, cache, os.path.join(work, "cold"))
        size = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(cache) for f in fs)
        n = sum(len(fs) for _, _, fs in os.walk(cache))
        if args.baseline is not None:
            package = os.path.join(work, "baseline")
            if not export(args.baseline, package):
                raise SystemExit(f"--baseline {args.baseline}: not in this git checkout")
            base_cache = os.path.join(work, "base-cache")
            base_cold = call(argv, base_cache, os.path.join(work, "bcold"), package)
        warm, base_warm = [], []
        for k in range(args.repeat):  # alternated, so that a busy spell hits both alike
            warm.append(call(argv, cache, os.path.join(work, f"warm{k}")))
            if args.baseline is not None:
                base_warm.append(call(argv, base_cache, os.path.join(work, f"bwarm{k}"),
                                      package))
        helps, base_helps = [], []
        for _ in range(5):
            helps.append(help_seconds())
            if args.baseline is not None:
                base_helps.append(help_seconds(package))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    best_warm = min(warm)
    print(f"jaxtrack {args.command} as a whole process (best of {args.repeat}):")
    if off:  # --off 0 leaves them out
        print(f"  cache off  {min(off):6.1f} s   (all calls: {', '.join(f'{v:.1f}' for v in off)})")
    print(f"  cold cache {cold:6.1f} s   (compiles and stores {n} programs, {size / 2**20:.1f} MiB)")
    print(f"  warm cache {best_warm:6.2f} s   median {statistics.median(warm):.2f} s   (all calls: "
          f"{', '.join(f'{v:.2f}' for v in warm)})")
    print(f"  warm / off = {best_warm / min(off) if off else math.nan:.2f}; peak RSS of a call "
          f"{resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024:.0f} MiB")
    if args.baseline is not None:
        print(f"baseline {args.baseline}: cold {base_cold:.1f} s, warm {min(base_warm):.2f} s, "
              f"median {statistics.median(base_warm):.2f} s (all: "
              f"{', '.join(f'{v:.2f}' for v in base_warm)}); this tree / baseline: cold "
              f"{cold / base_cold:.2f}, warm {best_warm / min(base_warm):.2f} (best), "
              f"{statistics.median(warm) / statistics.median(base_warm):.2f} (median)")
    line = (f"jaxtrack --help as a whole process: best {min(helps):.2f} s, median "
            f"{statistics.median(helps):.2f} s of 5")
    if base_helps:
        line += (f"; baseline best {min(base_helps):.2f} s, median "
                 f"{statistics.median(base_helps):.2f} s; ratio (best) "
                 f"{min(helps) / min(base_helps):.2f}")
    print(line)


if __name__ == "__main__":
    main()
