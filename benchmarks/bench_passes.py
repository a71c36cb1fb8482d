"""Repeated passes over one irregularity: how the standard deviations fall with the number of
passes K, and whether they are honest, measured in one run.

    python benchmarks/bench_passes.py [--draws 60] [--full-fits 4] [--additive]
                                      [--amplitude-mm 10] [--align-draws 0] [--bootstrap 0]
                                      [--passes 1,2,4]

Twin passes (coarse resolution, a 10 mm / 12 m cosine at 40 m, 5 % of the first pass's
clean RMS as white sensor noise) at 300, 330, 315 and 345 km/h, each draw of the Chinese
PSD's irregularity under all of its passes, as passes of one line are. For K = 1, 2, 4
passes of each draw the settlement is estimated by generalised least squares linearised
at the truth (one Gauss-Newton step, the noise levels at their true values: the
estimator a converged fit is to first order), under

* ``shared``: one irregularity under every pass (``passes.shared_noise_model``, what
  ``fit`` does with several records by default);
* ``independent``: each pass its own irregularity (``noise="independent"``: what the fit
  of several records did before), which claims the information of K separate tracks.

Printed per K and treatment: each parameter's stated std (the same for every draw: the
linearised GLS's does not depend on the data), the spread of the estimates over the
draws (their std), and the share of draws whose estimate lies within +-2 stated stds of
the truth with its binomial 95 % interval (Wilson): an honest std covers about 95 %.
With ``--bootstrap M``, a third treatment: the shared model's estimates against the
standard deviations of a linearised parametric bootstrap (``inference.bootstrap``: M fresh
rails under every pass at the truth, the full model). Then ``--full-fits`` draws fitted by ``fit`` itself (levels estimated, LM from a start
off the truth) at K = 2, shared, beside the linearised estimate; with ``--align-draws``,
that many draws' second pass located 0.1-1.5 m short and lined up by ``fit(align=True)``,
the offsets' errors against their stds; wall times, compile time and peak memory.
"""

import argparse
import dataclasses
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from _stats import wilson  # noqa: E402

import jaxtrack as jt  # noqa: E402
from jaxtrack.inference.bootstrap import bootstrap  # noqa: E402
from jaxtrack.inference.covariance import jointly, per_pass, whitener  # noqa: E402
from jaxtrack.inference.noise import noise_model_for  # noqa: E402
from jaxtrack.inference.passes import shared_noise_model  # noqa: E402
from jaxtrack.resolution import model_resolution  # noqa: E402

_COMPILE = []


def _on_event(name, seconds, **_):
    if name == "/jax/core/compile/backend_compile_duration":
        _COMPILE.append(seconds)


TRACK = jt.Track(n_slabs=24, x_start=-47.5)
MODES, DT = model_resolution(TRACK, "coarse")
WAVE = (12.0, 40.0)  # m, the cosine's wavelength and centre
SPEEDS_KMH = (300.0, 330.0, 315.0, 345.0)
PROFILE = jt.CosineProfile((27.0, 52.0))
NAMES = ("amplitude", "wavelength", "centre")
UNITS = (1e3, 1.0, 1.0)  # mm, m, m


def _record(kmh, settlement, irregularity=None):
    return jt.synthesize(settlement, speed=kmh / 3.6, x0=25.0, track=TRACK, modes=MODES, dt=DT,
                         irregularity=irregularity, lead_in=50.0)


def _passes(truth, seed, sensor_std, additive=None):
    """One draw's passes; ``additive`` (each speed's clean record of the settlement alone):
    the settlement's response plus that of the irregularity on the unsettled track, so
    that the residual at the truth is the stationary response the noise model describes."""
    irr = jt.sample_irregularity(jax.random.PRNGKey(1000 + seed), TRACK.x_start, TRACK.x_end)
    out = []
    for k, kmh in enumerate(SPEEDS_KMH):
        if additive is None:
            rec = _record(kmh, jt.CosineSettlement(*truth), irr)
        else:
            # a settlement of a nanometre: the same samples, the irregularity's response alone
            alone = _record(kmh, jt.CosineSettlement(1e-9, *WAVE), irr)
            rec = dataclasses.replace(alone, acc=np.asarray(alone.acc)
                                      + np.asarray(additive[k].acc))
        noise = sensor_std * np.random.default_rng([seed, k]).normal(size=rec.acc.shape)
        rec = dataclasses.replace(rec, acc=np.asarray(rec.acc) + noise)
        out.append(jt.Experiment.from_record(rec, track=TRACK, modes=MODES, dt=DT))
    return out


def _jacobian_and_prediction(e, truth):
    """d(prediction)/d(params) and the prediction at the truth (m/s^2)."""
    def predict(q):
        return e.predict(PROFILE.settlement(q))

    p = jnp.asarray(truth)
    return np.asarray(jax.jacfwd(predict)(p)), np.asarray(predict(p))


def _alignment(draws, truth):
    """The second pass of each draw located 0.1-1.5 m short (a chainage offset): fitted with
    the first, lined up (``fit(align=True)``); the offsets' errors against their stds."""
    rng = np.random.default_rng(7)
    profile = jt.CosineProfile((27.0, 50.0))  # what a pass located 1.5 m short still covers
    print("\nlining up: K = 2 (300, 330 km/h), the second pass located o m short, o uniform in "
          "0.1-1.5 m; full fits with align=True")
    err, std, seconds = [], [], []
    for passes in draws:
        o = rng.uniform(0.1, 1.5)
        late = dataclasses.replace(passes[1].record,
                                   position=np.asarray(passes[1].record.position) - o)
        shifted = [passes[0], jt.Experiment.from_record(late, track=TRACK, modes=MODES, dt=DT)]
        t = time.perf_counter()
        res = jt.fit(shifted, profile, start=[0.008, 14.0, 41.0], align=True, progress=None)
        seconds.append(time.perf_counter() - t)
        err.append(res.offsets[0] - o)
        std.append(res.offsets_std[0])
        z = (res.params - truth) / res.std
        print(f"  o {o:.3f} m: estimated {res.offsets[0]:.3f} +- {res.offsets_std[0]:.3f} m; "
              f"settlement (estimate - truth) / std {z[0]:+.2f} {z[1]:+.2f} {z[2]:+.2f}; "
              f"{seconds[-1]:.0f} s")
    err, std = np.array(err), np.array(std)
    k = int(np.sum(np.abs(err) <= 2 * std))
    lo, hi = wilson(k, err.size)
    print(f"  offset error: RMS {np.sqrt(np.mean(err**2)):.3f} m, largest {np.max(np.abs(err)):.3f}"
          f" m, within 0.3 m {int(np.sum(np.abs(err) <= 0.3))} of {err.size}; median std "
          f"{np.median(std):.3f} m; within +-2 std {100 * k / err.size:.0f} % "
          f"[{100 * lo:.0f}-{100 * hi:.0f} %]; fits median {np.median(seconds):.0f} s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=60)
    ap.add_argument("--full-fits", type=int, default=4)
    ap.add_argument("--additive", action="store_true",
                    help="records as the settlement's response plus the irregularity's on the "
                         "unsettled track: the noise model's own assumption, which tells its "
                         "errors from the interaction of the two")
    ap.add_argument("--amplitude-mm", type=float, default=10.0)
    ap.add_argument("--align-draws", type=int, default=0,
                    help="draws whose second pass is located short and lined up by the fit")
    ap.add_argument("--passes", default="1,2,4",
                    help="the K to print, a comma list of 1, 2 and 4 (default all)")
    ap.add_argument("--bootstrap", type=int, default=0,
                    help="rails of a linearised parametric bootstrap at the truth "
                         "(inference.bootstrap) for the shared model's stds; 0: none")
    args = ap.parse_args()
    truth = np.array([1e-3 * args.amplitude_mm, *WAVE])
    jax.monitoring.register_event_duration_secs_listener(_on_event)
    t0 = time.perf_counter()
    clean = _record(SPEEDS_KMH[0], jt.CosineSettlement(*truth))
    sensor_std = 0.05 * float(np.sqrt(np.mean(np.asarray(clean.acc) ** 2)))
    additive = ([_record(kmh, jt.CosineSettlement(*truth)) for kmh in SPEEDS_KMH]
                if args.additive else None)
    draws = [_passes(truth, seed, sensor_std, additive) for seed in range(args.draws)]
    t_sim = time.perf_counter() - t0
    print(f"{args.draws} draws x {len(SPEEDS_KMH)} passes simulated in {t_sim:.0f} s; sensor "
          f"noise {sensor_std:.3g} m/s^2")
    # the Jacobian and the model at the truth do not depend on the draw: the first's serve
    J, model = zip(*[_jacobian_and_prediction(e, truth) for e in draws[0]])
    t1 = time.perf_counter()
    singles = [noise_model_for(e).at_levels(1.0, sensor_std) for e in draws[0]]
    shared = {K: shared_noise_model(draws[0][:K]).at_levels(1.0, sensor_std) for K in (1, 2, 4)}
    t_models = time.perf_counter() - t1
    print(f"noise models built in {t_models:.0f} s\n")
    print(f"{'K':>2s} {'noise model':12s} " + " ".join(
        f"{n + ' std':>16s} {'spread':>7s} {'+-2 std cover':>20s}" for n in NAMES))
    boot_s = 0.0
    for K in sorted({int(k) for k in args.passes.split(",")} & {1, 2, 4}):
        for name in ("shared", "independent") + (("bootstrap",) if args.bootstrap else ()):
            weigh = (per_pass([whitener(m) for m in singles[:K]]) if name == "independent"
                     else jointly(shared[K]))
            Jw = weigh(list(J[:K]))
            cov = np.linalg.inv(Jw.T @ Jw)
            std = np.sqrt(np.diag(cov))
            if name == "bootstrap":  # the shared model's estimates, the bootstrap's stds
                t = time.perf_counter()
                std = bootstrap(draws[0][:K], PROFILE, truth, shared[K], draws=args.bootstrap,
                                key=jax.random.PRNGKey(77)).std
                boot_s += time.perf_counter() - t
            est = []
            for passes in draws:
                r = [m - np.asarray(e.measured) for m, e in zip(model, passes[:K])]
                est.append(truth - cov @ (Jw.T @ weigh(r)))
            est = np.array(est)
            inside = np.abs(est - truth) <= 2 * std
            cells = []
            for j in range(3):
                k = int(inside[:, j].sum())
                lo, hi = wilson(k, len(draws))
                cells.append(f"{UNITS[j] * std[j]:16.3g} {UNITS[j] * est[:, j].std(ddof=1):7.3g} "
                             f"{100 * k / len(draws):7.0f} % [{100 * lo:3.0f}-{100 * hi:3.0f} %]")
            print(f"{K:2d} {name:12s} " + " ".join(cells))
    print("\n(amplitude in mm, wavelength and centre in m; spread: the estimates' std over the "
          "draws" + (f"; bootstrap: the shared model's estimates, the stds of a bootstrap of "
                     f"{args.bootstrap} fresh rails at the truth, {boot_s:.0f} s in all"
                     if args.bootstrap else "") + ")")
    if args.full_fits:
        print("\nfull fits at K = 2, shared (levels estimated, LM from 8 mm / 14 m / 41 m):")
        for passes in draws[:args.full_fits]:
            t = time.perf_counter()
            res = jt.fit(passes[:2], PROFILE, start=[0.008, 14.0, 41.0], progress=None)
            z = (res.params - truth) / res.std
            print(f"  std {UNITS[0] * res.std[0]:.3g} mm, {res.std[1]:.3g} m, {res.std[2]:.3g} m; "
                  f"(estimate - truth) / std {z[0]:+.2f} {z[1]:+.2f} {z[2]:+.2f}; "
                  f"irregularity x{res.noise.irregularity_scale:.2f}, sensor "
                  f"{res.noise.sensor_std:.3g} m/s^2; {time.perf_counter() - t:.0f} s")
    if args.align_draws:
        _alignment(draws[:args.align_draws], truth)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\nwall {time.perf_counter() - t0:.0f} s; compile {sum(_COMPILE):.0f} s in "
          f"{len(_COMPILE)} programs; peak memory {peak:.0f} MB")


if __name__ == "__main__":
    main()
