"""Inverse-solver cost: the multi-start batch against a loop of single evaluations, and
whole fits in units of one forward run, measured in one run.

    python benchmarks/bench_inverse.py [--resolution coarse|paper] [--baseline REV]

Compile once: two fits in one process, of two records with the same layout (other
settlement, noise draw and speed); the second reuses the first one's compiled
programs. Timed for this tree and for the package at ``--baseline`` (default: the
commit before fits took their records as arguments; exported with ``git archive``,
run in its own process; ``''`` skips it).

Twin experiments as in tests/test_inverse.py: a 70 m track (coarse) or the paper's
track (paper), 5 % noise, fitted with white noise by each least-squares optimiser in
the same run: Levenberg-Marquardt (the default; its Jacobian evaluations counted,
rejected steps included) and Adam + L-BFGS (``method="lbfgs"``, the default before;
its iterations include line-search trials only through their time).
"""

import argparse
import json
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np
from _baseline import run_at

import jaxtrack as jt
from jaxtrack.inference import experiment, solvers
from jaxtrack.inference.experiment import Experiment, synthesize
from jaxtrack.inference.fitting import fit
from jaxtrack.inference.profiles import CosineProfile, FreeProfile
from jaxtrack.resolution import RESOLUTIONS

# the last commit whose fits built closures over their records (recompiled per record)
BASELINE = "b145380"


def _setup(resolution):
    dt, rail_wl, base_wl = RESOLUTIONS[resolution]
    if resolution == "coarse":
        track, x0, c = jt.Track(n_slabs=14), 25.0, 40.0
    else:
        track, x0, c = jt.Track(), 32.5, 70.0
    modes = jt.ModeCounts.for_track(track, rail_wavelength=rail_wl, base_wavelength=base_wl)
    return dict(track=track, modes=modes, dt=dt), x0, c


def two_fits(resolution):
    """Seconds of two correlated-noise fits (cosine, started 10-20 % off) of two records with
    the same layout, in one process."""
    jax.config.update("jax_enable_x64", True)
    model, x0, c = _setup(resolution)
    times = []
    paper = resolution == "paper"
    for seed, (a, s, speed) in enumerate(((0.010, 10.0, 300.0), (0.007, 8.0, 290.0))):
        truth = jt.CosineSettlement(a, s, c)
        rec = synthesize(truth, speed=speed / 3.6, key=jax.random.PRNGKey(seed), x0=x0,
                         noise=0.05, duration=1.0 if paper else 0.5, **model)
        exp = Experiment.from_record(rec, **model)
        profile = CosineProfile(window=(c - 10.0, c + 10.0) if paper else (c - 8.0, c + 5.0))
        t0 = time.perf_counter()
        fit(exp, profile, start=[0.8 * a, 1.1 * s, c - 1.0], progress=None)
        times.append(time.perf_counter() - t0)
    return times


def _timed(f, *a):
    t0 = time.perf_counter()
    out = jax.block_until_ready(f(*a))
    return out, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolution", choices=tuple(RESOLUTIONS), default="coarse")
    ap.add_argument("--baseline", default=BASELINE,
                    help="git revision to compare with ('' skips it; default %(default)s)")
    ap.add_argument("--two-fits", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.two_fits:
        print(json.dumps(two_fits(args.resolution)))
        return
    jax.config.update("jax_enable_x64", True)

    # compile once: two records of one layout, this tree against the baseline
    for label, times in (("this tree", two_fits(args.resolution)),
                         (f"baseline {args.baseline}",
                          run_at(args.baseline, __file__, ["--two-fits", "--resolution",
                                                           args.resolution])
                          if args.baseline else None)):
        if times is None:
            print(f"{label}: not available (needs this git checkout)")
            continue
        print(f"{label}: two fits of two records, one layout: first {times[0]:.1f} s (compiles), "
              f"second {times[1]:.1f} s ({times[1] / times[0]:.2f} of the first)")
    jax.clear_caches()
    model, x0, c = _setup(args.resolution)
    modes = model["modes"]
    speed = 300.0 / 3.6
    truth = jt.CosineSettlement(0.010, 10.0, c)
    rec = synthesize(truth, speed=speed, key=jax.random.PRNGKey(0), x0=x0, noise=0.05, **model)
    exp = Experiment.from_record(rec, **model)
    profile = CosineProfile(window=exp.coverage)
    print(f"{args.resolution}: {rec.n} samples, {rec.elapsed[-1]:.3f} s of travel, {modes}")

    # one forward evaluation of the loss, and the multi-start batch against a loop
    loss_p = experiment.loss_fn(exp, profile)
    single = jax.jit(loss_p)
    P = jnp.asarray(profile.grid())
    _, t_compile1 = _timed(single, P[0])
    _, t_one = _timed(single, P[1])
    t0 = time.perf_counter()
    for p in P[:16]:
        single(p).block_until_ready()
    t_loop = (time.perf_counter() - t0) / 16
    batch = jax.jit(jax.vmap(loss_p))
    _, t_compile_b = _timed(batch, P)
    _, t_batch = _timed(batch, P)
    theta = profile.to_unconstrained(P[1])
    vg = jax.jit(jax.value_and_grad(lambda th: loss_p(profile.to_physical(th))))
    _, t_compile_vg = _timed(vg, theta)
    _, t_vg = _timed(vg, theta)
    print(f"loss, one forward run: {t_one:.3f} s (compile {t_compile1:.1f} s); value and "
          f"gradient {t_vg:.3f} s = {t_vg / t_one:.1f} forward runs (compile {t_compile_vg:.1f} s)")
    print(f"multi-start, {P.shape[0]} starts: loop of single calls {t_loop:.3f} s/start, one vmap "
          f"batch {t_batch / P.shape[0]:.3f} s/start: ratio {t_batch / P.shape[0] / t_loop:.2f} "
          f"(batch compile {t_compile_b:.1f} s)")

    data, key = (exp.as_pass(),), solvers.profile_arg(profile)
    _, t_compile_j = _timed(lambda th: solvers.jacobian(th, data, profile=key), theta)
    _, t_jac = _timed(lambda th: solvers.jacobian(th, data, profile=key), theta)
    print(f"Jacobian ({profile.n_params} forward-mode columns) {t_jac:.3f} s = "
          f"{t_jac / t_one:.1f} forward runs (compile {t_compile_j:.1f} s)")

    # whole fits by each optimiser, Jacobian evaluations counted as they run
    count = [0]
    original = solvers.jacobian

    def counting(theta_, passes, profile):
        count[0] += 1
        return original(theta_, passes, profile=profile)

    truth2 = jt.SettlementSum((jt.CosineSettlement(0.008, 8.0, c - 6.0),
                               jt.CosineSettlement(0.005, 10.0, c + 4.0)))
    exp2 = Experiment.from_record(
        synthesize(truth2, speed=speed, key=jax.random.PRNGKey(1), x0=x0, noise=0.05,
                   **model), **model)
    two = CosineProfile(window=exp2.coverage, count=2)
    free = FreeProfile(window=exp2.coverage)
    cases = (("cosine, start 30 % off", exp, profile, dict(start=[0.007, 13.0, c + 3.0])),
             ("cosine, multi-start", exp, profile, {}),
             ("two cosines, two-bump record, multi-start", exp2, two, {}),
             (f"free form, {free.n_params} nodes, from level", exp2, free,
              dict(start=np.zeros(free.n_params))))
    x = np.linspace(*free.window, 1001)
    solvers.jacobian = counting
    try:
        for name, e, prof, kw in cases:
            seconds = {}
            for method in ("lm", "lbfgs"):
                count[0] = 0
                r = fit(e, prof, noise="white", method=method, progress=None, **kw)
                seconds[method] = r.seconds
                what = (f"{r.iterations} steps, {count[0]} Jacobians" if method == "lm" else
                        f"{r.iterations} iterations")
                if prof is free:
                    rms = np.sqrt(np.mean((np.asarray(r.settlement(x)) - np.asarray(truth2(x)))
                                          ** 2))
                    found = f"RMS error {100 * rms / 0.008:.1f} % of the peak"
                else:
                    found = prof.describe(r.params)
                print(f"{name}, {method}: {r.seconds:.1f} s, {what}, converged {r.converged}, "
                      f"data loss {r.data_loss:.4g}; {found}")
            print(f"  lm / lbfgs time: {seconds['lm'] / seconds['lbfgs']:.2f}")
    finally:
        solvers.jacobian = original
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
