"""Fit a settlement profile to a measured car-body acceleration record.

``Experiment`` is the forward model on the record's time grid: settlement in,
car-body acceleration at the measured times out (optionally band-passed). The
loss is ``mean(r^2) / mean(a_meas^2) + penalty``, r the residual: dimensionless,
1 for a model that predicts nothing. ``fit`` minimises it over a profile's
unconstrained parameters (``jaxtrack.profiles``): a coarse grid of starts in one
``vmap`` batch, the best start warmed up by Adam, then L-BFGS with a zoom line
search (optax) to gradient or loss tolerance. The uncertainty is the
Gauss-Newton covariance at the optimum, scaled by the residual variance.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._pytree import check_range
from .contact import ExactContact, SmoothContact
from .dynamics import CLEARANCE, DEFAULT_DT, DEFAULT_X0, plan_run, simulate
from .modal import ModeCounts
from .record import Record
from .scenario import Scenario
from .settlement import check_on_track
from .track import Track
from .vehicle import Vehicle

__all__ = ["Experiment", "FitResult", "fit", "synthesize", "DEFAULT_RATE"]

DEFAULT_RATE = 500.0  # Hz, a common sampling rate of car-body accelerometers
DEFAULT_MAX_ITER = 100  # L-BFGS iterations at most
DEFAULT_ADAM_STEPS = 15  # Adam warm-up steps before L-BFGS


def _bandpass(y, rate, band):
    """Zero-phase brick-wall band-pass by FFT (linear in y, so exact gradients)."""
    lo, hi = band
    n = y.shape[-1]
    f = np.fft.rfftfreq(n, 1.0 / rate)
    keep = jnp.asarray((f >= lo) & (f <= hi), dtype=y.dtype)
    return jnp.fft.irfft(jnp.fft.rfft(y - jnp.mean(y)) * keep, n)


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A record and the model it is compared with.

    ``sensor_offset`` (m, forward +) is where the accelerometer sits on the car
    body relative to its centre (pitch adds ``offset * pitch acceleration``).
    ``band`` (Hz) band-passes both series before they are compared; it needs a
    uniformly sampled record. Build with ``Experiment.from_record``.
    """

    record: Record
    speed: float  # m/s
    x0: float  # m, leading wheelset at the first sample
    track: Track
    vehicle: Vehicle
    modes: ModeCounts
    dt: float
    contact: object
    sensor_offset: float = 0.0
    band: tuple | None = None
    irregularity: object = None

    @classmethod
    def from_record(cls, record, *, speed=None, x0=None, track=None, vehicle=None, modes=None,
                    dt=DEFAULT_DT, contact=None, sensor_offset=0.0, band=None,
                    irregularity=None):
        track = Track() if track is None else track
        vehicle = Vehicle() if vehicle is None else vehicle
        if not isinstance(vehicle, Vehicle):
            raise ValueError("vehicle must be a single-car Vehicle: the record is one "
                             f"accelerometer on one car body; got {type(vehicle).__name__}")
        speed, x0 = record.kinematics(speed, x0)
        check_range("speed", speed, 0.0, lo_open=True, unit="m/s")
        check_range("sensor_offset", sensor_offset, -0.5 * float(vehicle.bogie_distance) - 5.0,
                    0.5 * float(vehicle.bogie_distance) + 5.0, unit="m")
        if band is not None:
            lo, hi = (float(v) for v in band)
            if not record.is_uniform():
                raise ValueError("band-pass (band) needs a uniformly sampled record; the time "
                                 f"steps of {record.source} vary")
            nyq = 0.5 * (record.n - 1) / float(record.elapsed[-1])
            check_range("band[0]", lo, 0.0, unit="Hz")
            check_range("band[1]", hi, lo, nyq, lo_open=True, unit="Hz")
            band = (lo, hi)
        exp = cls(record=record, speed=float(speed), x0=float(x0), track=track,
                  vehicle=vehicle, modes=ModeCounts.for_track(track) if modes is None else modes,
                  dt=float(dt), contact=SmoothContact() if contact is None else contact,
                  sensor_offset=float(sensor_offset), band=band, irregularity=irregularity)
        exp._check_on_track()
        return exp

    @property
    def duration(self) -> float:
        return float(self.record.elapsed[-1]) + self.dt

    @property
    def _rear_offset(self) -> float:
        return float(self.vehicle.bogie_distance + self.vehicle.wheelbase)

    @property
    def coverage(self):
        """(lo, hi) m: the stretch every wheelset crosses during the record.

        A settlement inside it is entered by the leading wheelset after the first
        sample and left by the rear one before the last.
        """
        return self.x0, self.x0 + self.speed * float(self.record.elapsed[-1]) - self._rear_offset

    def _check_on_track(self):
        plan = plan_run(self.track, self.vehicle, x0=self.x0, speed=self.speed, dt=self.dt,
                        duration=self.duration, check=False).check_start()
        if plan.end > plan.track_end:
            raise ValueError(
                f"the record is too long for the track: the leading wheelset would reach "
                f"x = {plan.end:.4g} m > {plan.track_end:g} m (track end); at "
                f"{3.6 * self.speed:g} km/h from x0 = {self.x0:g} m the record may last at "
                f"most {plan.longest - self.dt:.4g} s")

    def check_window(self, window, shortest):
        """Raise unless ``window`` lies in the coverage and is longer than ``shortest`` (m)."""
        lo, hi = self.coverage
        t_need = (shortest + self._rear_offset) / self.speed
        if hi - lo < shortest:
            raise ValueError(
                f"the record does not cover a settlement section: the leading wheelset enters "
                f"at {lo:g} m and the rear wheelset is at {hi:g} m at the last sample, so no "
                f"section of {shortest:g} m or more is crossed by every wheelset; at "
                f"{3.6 * self.speed:g} km/h the record must last at least {t_need:.3g} s")
        w0, w1 = (float(v) for v in window)
        if w0 < lo - 1e-9 or w1 > hi + 1e-9:
            raise ValueError(f"the record does not cover the section [{w0:g}, {w1:g}] m: every "
                             f"wheelset crosses only [{lo:.4g}, {hi:.4g}] m during it")

    def _model(self, settlement):
        r = simulate(Scenario(self.track, self.vehicle, settlement, speed=self.speed,
                              contact=self.contact, irregularity=self.irregularity, x0=self.x0),
                     modes=self.modes, dt=self.dt, duration=self.duration)
        acc = r.carbody_acc + self.sensor_offset * r.carbody_pitch_acc
        return jnp.interp(jnp.asarray(self.record.elapsed), r.t, acc)

    @property
    def residual_dof(self) -> int:
        """Independent values in a residual: n, or the rank of the band-pass projection.

        The band-pass keeps a subspace of the record (two real dimensions per kept
        frequency, one at the Nyquist frequency, none at 0 Hz since the mean is
        removed); a residual variance estimated over all n samples would be too
        small by that rank over n.
        """
        n = self.record.n
        if self.band is None:
            return n
        rate = (n - 1) / float(self.record.elapsed[-1])
        f = np.fft.rfftfreq(n, 1.0 / rate)
        keep = (f >= self.band[0]) & (f <= self.band[1])
        weight = np.full(f.size, 2)
        weight[0] = 0
        if n % 2 == 0:
            weight[-1] = 1
        return int(np.sum(weight[keep]))

    def _filter(self, y):
        if self.band is None:
            return y
        rate = (self.record.n - 1) / float(self.record.elapsed[-1])
        return _bandpass(y, rate, self.band)

    def predict(self, settlement):
        """Model car-body acceleration (m/s^2) at the record's times, band-passed if asked."""
        return self._filter(self._model(settlement))

    @property
    def measured(self):
        return self._filter(jnp.asarray(self.record.acc))

    def residual(self, settlement):
        return self.predict(settlement) - self.measured

    @property
    def reference_power(self) -> float:
        """mean(a_meas^2) (m^2/s^4), the loss's normaliser."""
        power = float(jnp.mean(self.measured**2))
        if power <= 0.0:
            raise ValueError(f"{self.record.source}: the measured acceleration is identically "
                             "zero (in the band); there is nothing to fit")
        return power


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The optimum and how it was reached. ``params``, ``std``, ``cov`` in SI."""

    profile: object
    params: np.ndarray
    std: np.ndarray
    cov: np.ndarray
    loss: float  # data term + penalty, at the optimum
    data_loss: float  # mean(r^2) / mean(a_meas^2)
    residual_rms: float  # m/s^2
    iterations: int  # Adam + L-BFGS steps
    converged: bool
    reason: str
    start: np.ndarray  # the chosen start (physical)
    grid: np.ndarray  # (n, n_params) multi-start points
    grid_loss: np.ndarray  # (n,)
    history: tuple  # ((iteration, phase, loss, max |grad|), ...) at the point each step left
    predicted: np.ndarray  # (n_samples,) m/s^2
    measured: np.ndarray
    seconds: float

    @property
    def settlement(self):
        return self.profile.settlement(jnp.asarray(self.params))


def _loss_fn(exp, profile):
    power = exp.reference_power
    measured = exp.measured

    def loss_p(p):
        r = exp.predict(profile.settlement(p)) - measured
        return jnp.mean(r**2) / power + profile.penalty(p)

    return loss_p


def fit(exp: Experiment, profile, *, start=None, grid=None, adam_steps=DEFAULT_ADAM_STEPS,
        adam_lr=0.05, max_iter=DEFAULT_MAX_ITER, gtol=1e-6, ftol=1e-5, patience=3, progress=print) -> FitResult:
    """Minimise the loss over ``profile``'s parameters; see the module docstring.

    ``start`` (physical p) skips the multi-start grid; ``grid`` replaces the
    profile's default one. Stops when the gradient's largest component (with
    respect to the unconstrained parameters) is below ``gtol``, or the loss has
    changed by less than ``ftol`` (relative) ``patience`` iterations running;
    ``converged`` is False when ``max_iter`` L-BFGS iterations pass first. The
    default ftol is a change of 1e-5 n in chi^2 = n loss / (residual variance / P):
    under 0.1 for records of up to 10 000 samples, far inside the noise.
    """
    t_start = time.perf_counter()
    say = progress if progress is not None else (lambda *a, **k: None)
    lo, hi = profile.window
    exp.check_window((lo, hi), profile.shortest)
    check_range("max_iter", max_iter, 1)
    check_range("adam_steps", adam_steps, 0)
    loss_p = _loss_fn(exp, profile)

    if start is None:
        P = np.asarray(profile.grid() if grid is None else grid, float)
        say(f"multi-start: {P.shape[0]} starts in one vmap batch")
        grid_loss = np.asarray(jax.jit(jax.vmap(loss_p))(jnp.asarray(P)))
        if not np.any(np.isfinite(grid_loss)):
            raise FloatingPointError("every multi-start loss is non-finite")
        best = int(np.nanargmin(grid_loss))
        p0 = P[best]
        say(f"  best start loss {grid_loss[best]:.4g}: {profile.describe(p0)}")
    else:
        p0 = np.asarray(start, float)
        if p0.shape != (profile.n_params,):
            raise ValueError(f"start must have {profile.n_params} parameters "
                             f"({', '.join(profile.names)}); got shape {p0.shape}")
        P, grid_loss = p0[None, :], np.full(1, np.nan)
    theta0 = profile.to_unconstrained(p0)

    def loss_theta(theta):
        return loss_p(profile.to_physical(theta))

    history, it = [], 0
    init, step = _stepper(loss_theta, adam_lr)
    theta = theta0
    # strong types throughout: optax's initial state holds weakly typed scalars,
    # and a state whose types change between calls would recompile the step
    state = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), init(theta))
    converged, reason, still, last = False, f"max_iter ({max_iter}) reached", 0, None
    for k in range(adam_steps + max_iter):
        in_adam = k < adam_steps
        new_theta, new_state, value, g = step(theta, state, in_adam)
        value = float(value)
        if not math.isfinite(value):
            raise FloatingPointError(f"the loss became non-finite at iteration {it + 1}")
        gmax = float(jnp.max(jnp.abs(g)))
        if not in_adam and gmax <= gtol:  # the point just evaluated is the optimum: keep it
            converged, reason = True, f"gradient <= gtol ({gtol:g})"
            break
        it += 1
        _log(history, say, it, "adam" if in_adam else "lbfgs", value, gmax, profile, theta)
        theta, state = new_theta, new_state
        if in_adam:
            continue
        still = still + 1 if last is not None and abs(last - value) <= ftol * abs(value) else 0
        last = value
        if still >= patience:
            converged, reason = True, f"loss change <= ftol ({ftol:g}) for {patience} iterations"
            break

    p = np.asarray(profile.to_physical(theta))
    cov, r = gauss_newton_covariance(exp, profile, p, return_residual=True)
    measured = np.asarray(exp.measured)
    predicted = measured + r
    penalty = float(profile.penalty(jnp.asarray(p)))
    data_loss = float(np.mean(r**2)) / exp.reference_power
    final = data_loss + penalty
    result = FitResult(
        profile=profile, params=p, std=np.sqrt(np.clip(np.diag(cov), 0.0, None)), cov=cov,
        loss=final, data_loss=data_loss,
        residual_rms=float(np.sqrt(np.mean(r**2))), iterations=it,
        converged=converged, reason=reason, start=p0, grid=P, grid_loss=grid_loss,
        history=tuple(history), predicted=predicted, measured=measured,
        seconds=time.perf_counter() - t_start)
    say(f"{'converged' if converged else 'NOT converged'} after {it} iterations ({reason}); "
        f"loss {final:.4g}, residual RMS {result.residual_rms:.4g} m/s^2")
    return result


def _log(history, say, it, phase, value, gmax, profile, theta):
    history.append((it, phase, value, gmax))
    say(f"  {it:4d} {phase:5s} loss {value:.6g}  |grad| {gmax:.3g}  "
        f"{profile.describe(profile.to_physical(theta))}")


def _stepper(loss_theta, adam_lr):
    """One jitted step for both phases: Adam (warm-up) or L-BFGS with a zoom line search.

    Both share the value and gradient at the current point, which L-BFGS keeps
    in its state from the line search, so each iteration costs one gradient
    plus whatever extra points the line search tries.
    """
    adam, lbfgs = optax.adam(adam_lr), optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss_theta)

    def init(theta):
        return adam.init(theta), lbfgs.init(theta)

    @jax.jit
    def step(theta, state, in_adam):
        adam_state, lbfgs_state = state
        value, g = value_and_grad(theta, state=lbfgs_state)

        def by_adam():
            updates, new = adam.update(g, adam_state, theta)
            return updates, (new, lbfgs_state)

        def by_lbfgs():
            updates, new = lbfgs.update(g, lbfgs_state, theta, value=value, grad=g,
                                        value_fn=loss_theta)
            return updates, (adam_state, new)

        updates, state = jax.lax.cond(in_adam, by_adam, by_lbfgs)
        return optax.apply_updates(theta, updates), state, value, g

    return init, step


def _normal_matrix(exp, profile, p):
    """Residual r, its Jacobian J wrt p, and A = J^T J + n P H / 2 (H: penalty Hessian).

    The Gauss-Newton Hessian of the loss with respect to p is 2 A / (n P).
    """
    p = jnp.asarray(p, float)
    residual = lambda q: exp.residual(profile.settlement(q))  # noqa: E731
    J, r = jax.jacfwd(lambda q: (residual(q),) * 2, has_aux=True)(p)
    J, r = np.asarray(J), np.asarray(r)
    n = J.shape[0]
    A = J.T @ J + 0.5 * n * exp.reference_power * np.asarray(jax.hessian(profile.penalty)(p))
    return r, J, 0.5 * (A + A.T)


def gauss_newton_covariance(exp: Experiment, profile, p, *, return_residual=False):
    """Covariance (SI) of the fitted physical parameters.

    With J the Jacobian of the residual (m/s^2) with respect to p, s^2 the
    residual variance on dof - n_p degrees of freedom (dof = n, or the band-pass
    rank: ``Experiment.residual_dof``) and H the Hessian of the
    penalty: cov = s^2 (J^T J + n P H / 2)^-1, P = mean(a_meas^2). For a plain
    least-squares fit (no penalty) this is the textbook s^2 (J^T J)^-1; the
    penalty term is its Gaussian-prior counterpart. Directions the data do not
    determine come out with infinite variance (NaN covariances) rather than a
    pseudo-inverse's 0.
    """
    r, J, A = _normal_matrix(exp, profile, p)
    n, k = J.shape
    dof = getattr(exp, "residual_dof", n)
    if dof <= k:
        raise ValueError(f"the residual has {dof} independent values, not more than the {k} "
                         "parameters: widen the band (band) or fit fewer parameters")
    s2 = float(r @ r) / (dof - k)
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    good = w > 1e-12 * max(w.max(), 0.0)
    cov = (V[:, good] / w[good]) @ V[:, good].T
    undetermined = np.any(np.abs(V[:, ~good]) > 1e-8, axis=1)
    cov[undetermined, :] = np.nan  # no correlation either
    cov[:, undetermined] = np.nan
    cov[undetermined, undetermined] = np.inf
    return (s2 * cov, r) if return_residual else s2 * cov


def synthesize(settlement, *, speed, key=None, x0=DEFAULT_X0, duration=None, rate=DEFAULT_RATE,
               noise=0.0, irregularity=None, track=None, vehicle=None, modes=None,
               dt=DEFAULT_DT, contact=None, sensor_offset=0.0, with_position=True) -> Record:
    """A synthetic record from the model: what a twin experiment fits.

    The model runs with ``contact`` (default exact, the paper's law); the record
    is sampled at ``rate`` Hz and gets Gaussian noise of standard deviation
    ``noise`` times the clean signal's RMS. ``duration`` defaults to until the
    rear wheelset is 20 m past the section (within the track).
    """
    track = Track() if track is None else track
    vehicle = Vehicle() if vehicle is None else vehicle
    check_on_track(settlement, track)
    check_range("speed", speed, 0.0, lo_open=True, unit="m/s")
    check_range("rate", rate, 0.0, lo_open=True, unit="Hz")
    check_range("noise", noise, 0.0, unit="(fraction of the signal RMS)")
    rear = float(vehicle.bogie_distance + vehicle.wheelbase)
    if duration is None:
        hi = float(settlement.section[1])
        duration = (hi + CLEARANCE + rear - x0) / speed
        # the model runs one step past the last sample (Experiment.duration)
        plan = plan_run(track, vehicle, x0=x0, speed=speed, dt=dt, duration=duration, check=False)
        duration = min(duration, plan.longest - dt)
    check_range("duration", duration, 0.0, lo_open=True, unit="s")
    section = getattr(settlement, "section", None)
    if section is not None:
        rear_end = x0 + speed * float(duration) - rear
        if float(section[0]) < x0 or float(section[1]) > rear_end:
            raise ValueError(
                f"the record would not cover the section [{float(section[0]):g}, "
                f"{float(section[1]):g}] m: every wheelset crosses only [{x0:g}, "
                f"{rear_end:.4g}] m (x0, duration and the track end limit it)")
    n = int(math.floor(duration * rate + 1e-9)) + 1
    t = np.arange(n) / rate
    draft = Record(time=t, acc=np.zeros(n), position=x0 + speed * t, source="synthetic record")
    exp = Experiment.from_record(draft, speed=speed, x0=x0, track=track, vehicle=vehicle,
                                 modes=modes, dt=dt,
                                 contact=ExactContact() if contact is None else contact,
                                 sensor_offset=sensor_offset, irregularity=irregularity)
    clean = np.asarray(exp._model(settlement))
    if noise > 0.0:
        if key is None:
            raise ValueError("noise > 0 needs a PRNG key (key=jax.random.PRNGKey(seed))")
        sigma = noise * float(np.sqrt(np.mean(clean**2)))
        clean = clean + sigma * np.asarray(jax.random.normal(key, (n,), dtype=jnp.float64
                                                             if jax.config.jax_enable_x64
                                                             else jnp.float32))
    return Record(time=t, acc=clean, position=draft.position if with_position else None,
                  source="synthetic record")
