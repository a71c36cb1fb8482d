"""Are the fitted uncertainties honest? Twin records with random irregularity, in vmap batches.

    python benchmarks/bench_calibration.py [--seeds 12] [--lead-in-m 150] [--passes 1,2,4]
        [--shapes 6/8,10/12,15/25] [--source irregularity|gaussian] [--start off|truth]
        [--save FILE.npz]

Records: for each of three settlements (6 mm / 8 m, 10 mm / 12 m, 15 mm / 25 m) and
``--seeds`` independent seeds, the full nonlinear model (exact contact, coarse
resolution) runs over its own random irregularity sample (Chinese high-speed PSD,
2-200 m) from 100 m before the record starts (``synthesize(lead_in=...)``: the
start from rest dies out first, as in a record cut from a longer run; the car
body's slow, overdamped bounce mode decays by e^-1 in about 0.36 s), sampled at
500 Hz, plus white noise of 5 % of the clean signal's RMS. The records are made in
one vmap batch.

Fits: the library's generalised least-squares solver (``solvers.gls_solver``,
Levenberg-Marquardt on the whitened residual, smooth-contact model) in vmap
batches over the records, from a start 20 % off in amplitude, 15 % in wavelength
and 1 m in centre (the multi-start search that ``fit`` runs first is not what is
calibrated here):

* white: Sigma = s^2 I, the ordinary least-squares fit and its covariance
  s^2 (J^T J)^-1 (``fit(noise="white")``);
* correlated: the white fit's residual gives the noise levels (``NoiseModel.estimate``),
  then GLS, the levels again, GLS again, and the covariance (J_w^T J_w)^-1
  (``fit(noise="correlated")``, the default).

Printed per parameter: the median absolute error (relative for amplitude and
wavelength) and the share of truths inside +-1 sigma and +-2 sigma, for each
shape and for all records; then the time per fit. Last, several passes: the
10 mm / 12 m records grouped into joint fits of 1, 2, 4 passes (``fit`` with a
list of experiments, each pass its own noise levels), with the median standard
deviation and the coverage at each count.

``--source gaussian`` is the control experiment: the records are the clean
settled response (exact contact, no irregularity) plus a draw from the noise
model itself (N(0, R + sigma^2 I), PSD at its published level, sigma = 5 % of the
clean RMS). The noise model is then exactly right, and what remains of any
miscalibration is the fit's own: the nonlinearity of the response in the
parameters (the Gauss-Newton covariance is a linearisation) and the estimated
levels. ``--start truth`` starts every fit at the truth. After the fits it prints
how many are still moving at the last Levenberg-Marquardt step and in how many
the GLS objective is lower at the truth than at the estimate (a secondary
minimum, or a fit stopped early).
"""

import argparse
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxtrack as jt
from jaxtrack.inference import fitting, solvers
from jaxtrack.inference.covariance import gauss_newton_covariance
from jaxtrack.inference.experiment import Experiment
from jaxtrack.inference.noise import noise_model_for
from jaxtrack.record import Record
from jaxtrack.resolution import model_resolution

SHAPES = ((0.006, 8.0), (0.010, 12.0), (0.015, 25.0))  # amplitude m, wavelength m
CENTRE = 45.0  # m
X0, RATE, NOISE = 25.0, 500.0, 0.05
SPEED = 300 / 3.6
WINDOW = (27.0, 66.0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=12, help="records per shape (default 12)")
    ap.add_argument("--lm-steps", type=int, default=fitting.DEFAULT_LM_STEPS)
    ap.add_argument("--lead-in-m", type=float, default=100.0)
    ap.add_argument("--passes", default="1,2,4", help="pass counts of the joint fits")
    ap.add_argument("--shapes", default=",".join(f"{1e3 * a:g}/{w:g}" for a, w in SHAPES),
                    help="settlements as amplitude_mm/wavelength_m, comma-separated")
    ap.add_argument("--source", choices=("irregularity", "gaussian"), default="irregularity",
                    help="what the noise in the records is (gaussian: a draw from the noise "
                         "model, the control experiment)")
    ap.add_argument("--start", choices=("off", "truth"), default="off",
                    help="where each fit starts: 20 %% / 15 %% / 1 m off the truth (default), "
                         "or at the truth (what a perfect global search would give)")
    ap.add_argument("--save", default=None, help="write the estimates to this .npz")
    args = ap.parse_args()
    shapes = tuple((1e-3 * float(a), float(w))
                   for a, w in (v.split("/") for v in args.shapes.split(",")))
    jax.config.update("jax_enable_x64", True)
    LEAD_IN = args.lead_in_m
    # room for the lead-in and the rear wheelset behind it, and the run past the section
    first = -2.5 - 5.0 * np.ceil((LEAD_IN + 20.0 - X0 - 2.5) / 5.0)
    track = jt.Track(n_slabs=int(round((112.5 - first) / 5.0)), x_start=first)
    modes, dt = model_resolution(track, "coarse")
    vehicle = jt.Vehicle()
    rear = vehicle.wheelset_span
    duration = (CENTRE + 12.5 + 30.0 + rear - X0) / SPEED  # the longest shape's rear 30 m past
    n = int(np.floor(duration * RATE)) + 1
    n_lead = int(round(LEAD_IN / SPEED * RATE))
    t_model = np.arange(n_lead + n) / RATE
    start = X0 - SPEED * n_lead / RATE

    # --- records, one vmap batch
    truths = np.array([(a, w, CENTRE) for a, w in shapes for _ in range(args.seeds)])
    seeds = np.arange(truths.shape[0])
    draft = Record(time=t_model, acc=np.zeros(t_model.size), position=start + SPEED * t_model)
    maker = Experiment.from_record(draft, track=track, vehicle=vehicle, modes=modes, dt=dt,
                                   contact=jt.ExactContact())

    gaussian = args.source == "gaussian"

    def record(p, seed):
        if gaussian:
            m = maker
        else:
            irr = jt.sample_irregularity(jax.random.PRNGKey(1000 + seed), track.x_start,
                                         track.x_end)
            m = Experiment(**{**maker.__dict__, "irregularity": irr})
        clean = m.predict(jt.CosineSettlement(p[0], p[1], p[2]))[n_lead:]
        sigma = NOISE * jnp.sqrt(jnp.mean(clean**2))
        return clean + sigma * jax.random.normal(jax.random.PRNGKey(seed), clean.shape)

    t0 = time.perf_counter()
    measured = np.asarray(jax.jit(jax.vmap(record))(jnp.asarray(truths), jnp.asarray(seeds)))
    rec = Record(time=np.arange(n) / RATE, acc=measured[0], position=X0 + SPEED * np.arange(n) / RATE)
    exp = Experiment.from_record(rec, track=track, vehicle=vehicle, modes=modes, dt=dt)
    base = noise_model_for(exp)
    if gaussian:  # + the irregularity response drawn from the noise model at the PSD's level
        # in the noise model's coordinates: the complement of the bias terms, which the
        # fit profiles out (a draw there is the projected noise)
        xi = np.random.default_rng(7).standard_normal((measured.shape[0], base.eigvals.size))
        measured = measured + (xi * np.sqrt(base.eigvals)) @ base.eigvecs.T
    t_records = time.perf_counter() - t0
    print(f"records ({args.source}): {t_records:.1f} s", flush=True)

    # --- fits, vmap batches over the records
    profile = jt.CosineProfile(WINDOW)
    off = (np.array([0.8, 1.15, 1.0]), np.array([0.0, 0.0, 1.0])) if args.start == "off" else \
        (np.ones(3), np.zeros(3))
    starts = np.stack([profile.to_unconstrained(p * off[0] + off[1]) for p in truths])
    solve = solvers.gls_solver(exp, profile, args.lm_steps)
    batch1 = jax.jit(jax.vmap(solve, in_axes=(0, (0,), (None,), (0,), None)))

    def batch(theta, meas, Ut, inv_sd, kappa):  # one pass per fit
        return batch1(theta, (meas,), (Ut,), (inv_sd,), kappa)

    t0 = time.perf_counter()
    eye = jnp.eye(n)
    ones = jnp.ones((truths.shape[0], n))
    theta_w, phi_w = batch(jnp.asarray(starts), jnp.asarray(measured), eye, ones, 1.0)
    t_white = time.perf_counter() - t0
    print(f"white fits: {t_white:.1f} s", flush=True)
    t0 = time.perf_counter()
    models = [None] * truths.shape[0]
    theta = theta_w
    for _ in range(fitting.DEFAULT_GLS_ROUNDS):
        P = np.asarray(jax.vmap(profile.to_physical)(theta))
        resid = np.stack([np.asarray(exp.predict(profile.settlement(jnp.asarray(p))))
                          for p in P]) - measured
        models = [base.estimate(r) for r in resid]
        for k, m in enumerate(models):  # each record's levels, the shared eigenbasis
            assert m.eigvecs is base.eigvecs, k
        inv_sd = jnp.asarray(np.stack([1.0 / np.sqrt(m.variances()) for m in models]))
        theta, phi_g = batch(theta, jnp.asarray(measured), jnp.asarray(base.eigvecs.T), inv_sd,
                             1.0)
    t_gls = time.perf_counter() - t0
    print(f"correlated fits: {t_gls:.1f} s", flush=True)
    for label, phi in (("white", phi_w), ("correlated (last round)", phi_g)):
        phi = np.asarray(phi)
        moving = np.abs(phi[:, -1] - phi[:, -2]) > 1e-6 * np.abs(phi[:, -1])
        print(f"  {label}: {moving.sum()} of {moving.size} fits still moving at the last "
              f"Levenberg-Marquardt step (relative change > 1e-6)")

    # --- local minima: is the GLS objective lower at the truth than at the estimate?
    Ut = jnp.asarray(base.eigvecs.T)

    def objective(p, meas, w):
        r = w * (Ut @ (exp.predict(profile.settlement(p)) - meas))
        return 0.5 * r @ r

    objective = jax.jit(jax.vmap(objective))
    P = jax.vmap(profile.to_physical)(theta)
    at_truth = np.asarray(objective(jnp.asarray(truths), jnp.asarray(measured), inv_sd))
    at_est = np.asarray(objective(P, jnp.asarray(measured), inv_sd))
    local = at_truth < at_est - 1e-9 * np.abs(at_est)
    print(f"  correlated: the objective is lower at the truth than at the estimate (a local "
          f"minimum) in {local.sum()} of {local.size} fits: records {np.flatnonzero(local)}",
          flush=True)

    # --- covariances and the table
    out = {}
    for label, th, noise in (("white", theta_w, None), ("correlated", theta, models)):
        est, std = [], []
        for k in range(truths.shape[0]):
            p = np.asarray(profile.to_physical(th[k]))
            e = Experiment(**{**exp.__dict__, "record": Record(rec.time, measured[k], rec.position)})
            cov = gauss_newton_covariance(e, profile, p, noise=None if noise is None else noise[k])
            est.append(p)
            std.append(np.sqrt(np.diag(cov)))
        out[label] = (np.array(est), np.array(std))

    print(f"{truths.shape[0]} twin records ({args.seeds} seeds x {len(shapes)} shapes), "
          f"{n} samples at {RATE:g} Hz, {3.6 * SPEED:g} km/h, coarse resolution, 5 % noise, "
          f"{'Gaussian noise from the noise model' if gaussian else 'random irregularity'}; fits in vmap batches of {truths.shape[0]}")
    names = ("amplitude", "wavelength", "centre")
    groups = [(f"{1e3 * a:g} mm / {w:g} m", np.isclose(truths[:, 0], a) & np.isclose(truths[:, 1], w))
              for a, w in shapes] + [("all", np.ones(truths.shape[0], bool))]
    if args.save:
        np.savez(args.save, truths=truths, **{f"{k}_{n}": v for k, (e, sd) in out.items()
                                              for n, v in (("est", e), ("std", sd))})
    for label in ("white", "correlated"):
        est, std = out[label]
        err = est - truths
        z = np.abs(err) / std
        print(f"\nnoise = {label}")
        print(f"  {'parameter':10s} {'records':>18s} {'median |error|':>15s} {'in +-1 sd':>10s} "
              f"{'in +-2 sd':>10s}")
        for j, name in enumerate(names):
            for tag, sel in groups:
                if j < 2:
                    med = f"{100 * np.median(np.abs(err[sel, j]) / truths[sel, j]):.2f} %"
                else:
                    med = f"{np.median(np.abs(err[sel, j])):.3f} m"
                print(f"  {name:10s} {tag:>18s} {med:>15s} {100 * np.mean(z[sel, j] <= 1):9.0f}% "
                      f"{100 * np.mean(z[sel, j] <= 2):9.0f}%")
    # --- several passes over one settlement: the 10 mm / 12 m records in joint fits
    sel = np.flatnonzero(np.isclose(truths[:, 0], 0.010) & np.isclose(truths[:, 1], 12.0))
    print("\nseveral passes (10 mm / 12 m, correlated noise): joint fits of K records, "
          "each pass its own noise levels")
    print(f"  {'K':>3s} {'fits':>5s} {'median sd: amplitude':>22s} {'wavelength':>11s} "
          f"{'centre':>9s} {'median |error| A':>17s}")
    t_passes = time.perf_counter()
    for K in (int(v) for v in args.passes.split(",")):
        groups = sel[:sel.size // K * K].reshape(-1, K)
        if groups.size == 0:
            continue
        joint = solvers.gls_solver((exp,) * K, profile, args.lm_steps)
        run = jax.jit(jax.vmap(joint, in_axes=(0, (0,) * K, (None,) * K, (0,) * K, None)))
        meas = tuple(jnp.asarray(measured[groups[:, j]]) for j in range(K))
        th0 = jnp.asarray(starts[groups[:, 0]])
        th, _ = run(th0, meas, (eye,) * K, (jnp.ones((groups.shape[0], n)),) * K, 1.0)
        for _ in range(fitting.DEFAULT_GLS_ROUNDS):
            P = np.asarray(jax.vmap(profile.to_physical)(th))
            ms = [[base.estimate(np.asarray(exp.predict(profile.settlement(jnp.asarray(P[g]))))
                                 - measured[groups[g, j]]) for j in range(K)]
                  for g in range(groups.shape[0])]
            inv = tuple(jnp.asarray(np.stack([1.0 / np.sqrt(ms[g][j].variances())
                                              for g in range(groups.shape[0])]))
                        for j in range(K))
            th, _ = run(th, meas, (jnp.asarray(base.eigvecs.T),) * K, inv, 1.0)
        P = np.asarray(jax.vmap(profile.to_physical)(th))
        sds = []
        for g in range(groups.shape[0]):
            es = [Experiment(**{**exp.__dict__, "record": Record(rec.time, measured[i],
                                                                 rec.position)})
                  for i in groups[g]]
            sds.append(np.sqrt(np.diag(gauss_newton_covariance(es, profile, P[g], noise=ms[g]))))
        sd = np.median(np.array(sds), axis=0)
        err = np.median(np.abs(P[:, 0] - 0.010)) / 0.010
        print(f"  {K:3d} {groups.shape[0]:5d} {1e3 * sd[0]:19.3f} mm {sd[1]:9.3f} m "
              f"{sd[2]:7.3f} m {100 * err:15.2f} %")
    t_passes = time.perf_counter() - t_passes

    scales = np.array([m.irregularity_scale for m in models])
    sensors = np.array([m.sensor_std for m in models])
    print(f"\nestimated levels: irregularity scale median {np.median(scales):.3g} (truth 1; "
          f"range {scales.min():.3g}-{scales.max():.3g}), sensor std median "
          f"{np.median(sensors):.3g} m/s^2")
    k = truths.shape[0]
    print(f"time: records {t_records:.1f} s; white fits {t_white:.1f} s ({t_white / k:.2f} s per "
          f"fit, compile included); GLS {t_gls:.1f} s ({t_gls / k:.2f} s per fit); "
          f"joint fits {t_passes:.1f} s; "
          f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
