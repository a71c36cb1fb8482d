"""Fit a settlement profile to a measured car-body acceleration record.

``Experiment`` is the forward model on the record's time grid: settlement in,
car-body acceleration at the measured times out (optionally band-passed). The
loss is ``mean(r^2) / mean(a_meas^2) + penalty``, r the residual: dimensionless,
1 for a model that predicts nothing. ``fit`` minimises it over a profile's
unconstrained parameters (``jaxtrack.profiles``): a coarse grid of starts in one
``vmap`` batch (at the coarse resolution preset), then from the best start
Levenberg-Marquardt on the residual (forward-mode Jacobians, one compiled
program per layout) until the Gauss-Newton model predicts no further decrease;
or, with ``method="lbfgs"``, Adam then L-BFGS with a zoom line search (optax).

Noise: by default (``noise="correlated"``) the residual is modelled as the
car-body response to random track irregularity plus white sensor noise
(``jaxtrack.noise``): after the least-squares fit above, the two noise levels
are estimated from its residual by maximum likelihood, and the fit is refined
by generalised least squares (Levenberg-Marquardt on the whitened residual),
re-estimating the levels once more. The uncertainty is the Gauss-Newton
covariance of that generalised least squares problem. ``noise="white"`` stops
after the first stage and scales the ordinary Gauss-Newton covariance by the
residual variance, which understates the error whenever the record holds
irregularity.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from ._pytree import check_range, pytree_dataclass, static
from .contact import ExactContact, SmoothContact
from .dynamics import (
    CLEARANCE,
    DEFAULT_DT,
    DEFAULT_X0,
    END_TOLERANCE,
    _travel,
    plan_run,
    simulate,
)
from .fixed_point import RESULTS
from .modal import ModeCounts
from .record import Record, speed_range
from .scenario import Scenario
from .settlement import check_on_track
from .track import Track
from .vehicle import Vehicle

if TYPE_CHECKING:
    from ._types import KeyLike, Profile, RealArrayLike
    from .contact import ContactLaw
    from .noise import NoiseModel
    from .profiles import AbstractProfile
    from .settlement import AbstractSettlement

__all__ = ["Experiment", "FitResult", "fit", "synthesize", "DEFAULT_RATE", "NOISE_MODELS",
           "levenberg_marquardt"]

DEFAULT_RATE = 500.0  # Hz, a common sampling rate of car-body accelerometers
DEFAULT_MAX_ITER = 100  # LM steps (or L-BFGS iterations) at most
DEFAULT_ADAM_STEPS = 15  # Adam warm-up steps before L-BFGS
NOISE_MODELS = ("correlated", "white")
# Marquardt damping (relative to the diagonal of J^T J) of the first least-squares step.
# A multi-start point is a poor approximation; from the paper's example's best start the
# undamped Gauss-Newton step overshoots (amplitude 12 -> 5 mm, loss 0.09 -> 0.28), and
# 1e-3, x4 per rejection, took four Jacobians to reach a damping that lowers the loss
# (0.06). The GLS rounds start at the least-squares optimum, with 1e-3.
START_DAMPING = 0.1
DEFAULT_GLS_ROUNDS = 2  # noise-level estimates, each followed by a GLS refinement
DEFAULT_LM_STEPS = 8  # Levenberg-Marquardt steps per refinement (Gauss-Newton converges in 3-5)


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
    uniformly sampled record. The model follows the record's smoothed positions
    (``Record.kinematics``: speed, x0, acceleration and jerk at the first sample);
    without positions it runs at the given constant speed. Build with
    ``Experiment.from_record``.
    """

    record: Record
    """The measured record the model is compared with."""
    speed: float
    """m/s, the leading wheelset's speed at the first sample."""
    x0: float
    """m, leading wheelset at the first sample."""
    track: Track
    """The model's track."""
    vehicle: Vehicle
    """The model's vehicle."""
    modes: ModeCounts
    """Its modal resolution."""
    dt: float
    """s, its time step."""
    contact: ContactLaw
    """Its subgrade law (a smooth one: the fit differentiates it)."""
    sensor_offset: float = 0.0
    """m, forward +: where the accelerometer sits on the car body relative to its centre (pitch
    adds ``offset * pitch acceleration``)."""
    band: tuple | None = None
    """(lo, hi) Hz: both series are band-passed to it before they are compared (None: not
    band-passed); it needs a uniformly sampled record."""
    irregularity: Profile | None = None
    """A known rail irregularity (m) the model runs over."""
    acceleration: float = 0.0
    """m/s^2 of the leading wheelset at the first sample."""
    jerk: float = 0.0
    """m/s^3, the rate of change of its acceleration."""

    @classmethod
    def from_record(cls, record, *, speed=None, x0=None, track=None, vehicle=None, modes=None,
                    dt=DEFAULT_DT, contact=None, sensor_offset=0.0, band=None,
                    irregularity=None, acceleration=None):
        track = Track() if track is None else track
        vehicle = Vehicle() if vehicle is None else vehicle
        if not isinstance(vehicle, Vehicle):
            raise ValueError("vehicle must be a single-car Vehicle: the record is one "
                             f"accelerometer on one car body; got {type(vehicle).__name__}")
        speed, x0, acc, jerk = record.kinematics(speed, x0)
        if acceleration is not None:  # a record without positions: the given braking
            if record.position is not None:
                raise ValueError("acceleration comes from the record's position_m column; "
                                 "give it only for a record without positions")
            acc = float(acceleration)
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
        record.check_no_gaps()
        exp = cls(record=record, speed=float(speed), x0=float(x0), track=track,
                  vehicle=vehicle, modes=ModeCounts.for_track(track) if modes is None else modes,
                  dt=float(dt), contact=SmoothContact() if contact is None else contact,
                  sensor_offset=float(sensor_offset), band=band, irregularity=irregularity,
                  acceleration=acc, jerk=jerk)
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
        return self.x0, self.position_at(float(self.record.elapsed[-1])) - self._rear_offset

    def position_at(self, t: RealArrayLike) -> jax.Array:
        """m, the leading wheelset at ``t`` s after the first sample."""
        return self.x0 + _travel(self.speed, self.acceleration, self.jerk, t)

    @property
    def speed_range(self):
        """(lowest, highest) m/s of the leading wheelset over the record."""
        return speed_range(self.record.elapsed, self.speed, self.acceleration, self.jerk)

    def _check_on_track(self):
        plan = plan_run(self.track, self.vehicle, x0=self.x0, speed=self.speed, dt=self.dt,
                        duration=self.duration, check=False, acceleration=self.acceleration,
                        jerk=self.jerk).check_start()
        stops = plan.stops
        if stops is not None and stops <= plan.covered:
            raise ValueError(f"the record's motion stops at t = {stops:.4g} s: the model "
                             "needs a train moving forward throughout")
        if plan.end > plan.track_end + END_TOLERANCE:
            raise ValueError(
                f"the record is too long for the track: the leading wheelset would reach "
                f"x = {plan.end:.4g} m > {plan.track_end:g} m (track end); at "
                f"{3.6 * self.speed:g} km/h from x0 = {self.x0:g} m the record may last at "
                f"most {plan.longest - self.dt:.4g} s")

    def check_window(self, window: tuple[float, float], shortest: float) -> None:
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

    def check_time_step(self, settlement: AbstractSettlement) -> None:
        """Refuse ``dt`` past the integrator's stability limit for this record's model with
        ``settlement`` (``dynamics.check_time_step``); the fit's compiled pieces cannot."""
        from .dynamics import check_time_step

        check_time_step(_scenario(self._data(), settlement), modes=self.modes, dt=self.dt)

    def _model(self, settlement):
        return _model_acc(self._data(), settlement)

    def _data(self) -> _Pass:
        """This experiment as the compiled fit sees it (see ``_Pass``)."""
        f = functools.partial(jnp.asarray, dtype=float)
        measured = f(self.measured)
        # the power's own check (nothing to fit) is fit's, not the forward model's
        # the static fields key the compiled programs: a run's length as whole steps (a
        # window's last elapsed time differs from another's by round-off, which would
        # compile the fit again for every window), the rate only where a band-pass uses it
        steps = math.ceil(self.duration / self.dt - 1e-9)
        return _Pass(self.track, self.vehicle, self.contact, self.irregularity, f(self.speed),
                     f(self.x0), f(self.acceleration), f(self.jerk), f(self.sensor_offset),
                     f(self.record.elapsed), measured, jnp.mean(measured**2),
                     modes=self.modes, dt=self.dt, duration=steps * self.dt, band=self.band,
                     rate=1.0 if self.band is None else self._rate)

    @property
    def _rate(self) -> float:
        return (self.record.n - 1) / float(self.record.elapsed[-1])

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
        return y if self.band is None else _bandpass(y, self._rate, self.band)

    def predict(self, settlement: AbstractSettlement) -> Float[Array, " n"]:
        """Model car-body acceleration (m/s^2) at the record's times, band-passed if asked."""
        return _predict(self._data(), settlement)  # what the compiled fit computes

    @property
    def measured(self):
        return self._filter(jnp.asarray(self.record.acc))

    def residual(self, settlement: AbstractSettlement) -> Float[Array, " n"]:
        return self.predict(settlement) - self.measured

    @property
    def reference_power(self) -> float:
        """mean(a_meas^2) (m^2/s^4), the loss's normaliser."""
        power = float(jnp.mean(self.measured**2))
        if power <= 0.0:
            raise ValueError(f"{self.record.source}: the measured acceleration is identically "
                             "zero (in the band); there is nothing to fit")
        return power


@pytree_dataclass
class _Pass:
    """One record as the compiled fit sees it: its data are pytree leaves and its
    layout (modes, time step, run length, band) static fields. Every jitted piece of
    ``fit`` takes passes as arguments, so a fit compiles once per layout and every
    later record, window or bootstrap sample with that layout reuses the programs.
    """

    track: Track
    vehicle: Vehicle
    contact: object
    irregularity: object
    speed: jnp.ndarray  # m/s, leading wheelset at the first sample
    x0: jnp.ndarray  # m
    acceleration: jnp.ndarray  # m/s^2
    jerk: jnp.ndarray  # m/s^3
    sensor_offset: jnp.ndarray  # m
    elapsed: jnp.ndarray  # (n,) s from the first sample
    measured: jnp.ndarray  # (n,) m/s^2, band-passed if asked
    power: jnp.ndarray  # mean(measured^2), the loss's normaliser
    modes: ModeCounts = static(None)
    dt: float = static(DEFAULT_DT)
    duration: float = static(1.0)  # s the model runs
    band: tuple | None = static(None)
    rate: float = static(1.0)  # Hz, for the band-pass


def _scenario(d: _Pass, settlement) -> Scenario:
    return Scenario(d.track, d.vehicle, settlement, speed=d.speed, contact=d.contact,
                    irregularity=d.irregularity, x0=d.x0, acceleration=d.acceleration,
                    jerk=d.jerk)


def _model_acc(d: _Pass, settlement):
    """(n,) model car-body acceleration at the sensor, at the record's times."""
    # throw=False: every parameter here was checked when its object was built, and the
    # run-time checks that throw would add are host callbacks, which keep the fit's
    # programs out of the persistent compilation cache (5 s of compilation each, every
    # process). A traced value out of range still cannot pass silently: it gives NaN,
    # which fit refuses.
    r = simulate(_scenario(d, settlement), modes=d.modes, dt=d.dt, duration=d.duration,
                 throw=False)
    acc = jnp.interp(d.elapsed, r.t, r.carbody_acc + d.sensor_offset * r.carbody_pitch_acc)
    return jnp.where(r.result == RESULTS.invalid_input, jnp.nan, acc)


def _predict(d: _Pass, settlement):
    y = _model_acc(d, settlement)
    return y if d.band is None else _bandpass(y, d.rate, d.band)


def _loss(p, passes, profile):
    """mean over passes of mean(r^2) / mean(a_meas^2), plus the penalty."""
    s = profile.settlement(p)
    data = sum(jnp.mean((_predict(d, s) - d.measured) ** 2) / d.power for d in passes)
    return data / len(passes) + profile.penalty(p)


@jax.jit
def _grid_losses(P, passes, profile):
    """Losses (n,) of the multi-start points ``P`` (n, n_params), one vmap batch, each at
    its best settlement scale, those scales (n,), and the losses at ``P`` as given (n,).

    The response is close to linear in the settlement's size, so each start is
    also judged at the scale c that minimises the loss of c x its prediction
    (closed form: the loss is quadratic in c when the penalty is), within
    ``_SCALES``. A start thus stands for every amplitude of its shape, and one
    amplitude per shape ranks the shapes as well as several. Profiles without
    ``scaled`` are judged as given (c = 1).
    """
    profile = _unwrap(profile)
    can_scale = hasattr(profile, "scaled")

    def one(p):
        s = profile.settlement(p)
        w = [1.0 / (len(passes) * d.measured.size * d.power) for d in passes]
        m = [_predict(d, s) for d in passes]
        a = sum(wi * mi @ d.measured for wi, mi, d in zip(w, m, passes))
        b = sum(wi * mi @ mi for wi, mi in zip(w, m)) + profile.penalty(p)
        yy = sum(wi * d.measured @ d.measured for wi, d in zip(w, passes))
        c = jnp.clip(a / b, *_SCALES) if can_scale else jnp.ones_like(a)
        return yy - 2.0 * c * a + c**2 * b, c, yy - 2.0 * a + b

    return jax.vmap(one)(P)


def _scaled_starts(P, passes, profile, key):
    """The multi-start points ``P`` each at its best scale (``_grid_losses``) and their
    losses there, evaluated exactly.

    The scale is judged as if the response were linear in the settlement's size; several
    times the grid's amplitude it is not (a short wave at the coarse preset was judged
    best at 5.5 times, where its true loss was 17 times the judged one, and the fit from it
    ran to a 0.58 m "settlement" that unloads the wheels). A second batch of the same
    shape, the same compiled program, evaluates every scaled start as it is."""
    loss, scale, _ = (np.asarray(v) for v in _grid_losses(jnp.asarray(P), passes,
                                                         profile=key))
    if not hasattr(profile, "scaled"):
        return P, loss
    S = np.stack([np.asarray(profile.scaled(p, c)) for p, c in zip(P, scale)])
    _, _, exact = _grid_losses(jnp.asarray(S), passes, profile=key)
    return S, np.asarray(exact)


_SCALES = (0.1, 10.0)  # the multi-start's settlement scales: a tenth to ten times the grid's


class _Static:
    """A profile that is not a registered pytree, as a jitted function's argument: a pytree
    node with no leaves, the profile itself its static part, so it compiles once per
    distinct value (hashable profiles, compared by value) or per object (unhashable ones)."""

    def __init__(self, value):
        self.value = value
        try:
            self._key = hash(value)
            self._by_value = True
        except TypeError:
            self._key, self._by_value = id(value), False

    def __hash__(self):
        return self._key

    def __eq__(self, other):
        if not isinstance(other, _Static) or self._by_value != other._by_value:
            return False
        return self.value == other.value if self._by_value else self.value is other.value


jax.tree_util.register_pytree_node(_Static, lambda s: ((), s), lambda s, _: s)


def _profile_arg(profile):
    """``profile`` as the jitted pieces take it. A registered pytree (``CosineProfile``) goes
    as it is: its window is a leaf, so a fit over another window of the same length reuses
    the programs (a scan compiles its fit once, not once per detection: each new program
    also keeps ~1 000 memory mappings of compiled code for the life of the process, and a
    long scan once ran into the kernel's vm.max_map_count). Any other is static."""
    return profile if getattr(type(profile), "_jaxtrack_pytree", False) else _Static(profile)


def _unwrap(profile):
    return profile.value if isinstance(profile, _Static) else profile


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The optimum and how it was reached. ``params``, ``std``, ``cov`` in SI."""

    profile: AbstractProfile
    """The profile fitted."""
    params: Float[np.ndarray, " n_params"]
    """SI (the profile's physical parameters)."""
    std: Float[np.ndarray, " n_params"]
    """Their standard deviations."""
    cov: Float[np.ndarray, "n_params n_params"]
    """Their covariance."""
    loss: float
    """Data term + penalty, at the optimum."""
    data_loss: float
    """mean(r^2) / mean(a_meas^2)."""
    residual_rms: float
    """m/s^2, the RMS of the residual at the optimum."""
    iterations: int
    """Optimiser steps (LM, or Adam + L-BFGS; plus the GLS's LM steps)."""
    converged: bool
    """The stopping rule was met (not max_iter)."""
    reason: str
    """Which rule stopped it."""
    start: Float[np.ndarray, " n_params"]
    """The chosen start (physical)."""
    grid: Float[np.ndarray, "n_starts n_params"]
    """Multi-start points."""
    grid_loss: Float[np.ndarray, " n_starts"]
    """Each start's loss at its best settlement scale (the start the fit takes is the
    lowest, so scaled)."""
    history: tuple
    """((iteration, phase, loss, max |grad|), ...) at the point each step left."""
    predicted: Float[np.ndarray, " n_samples"] | tuple
    """m/s^2 (several passes: one per pass)."""
    measured: Float[np.ndarray, " n_samples"] | tuple
    """m/s^2, as compared (band-passed)."""
    seconds: float
    """Wall time of the fit."""
    noise: NoiseModel | tuple | None = None
    """With its estimated levels (None: white)."""
    white: FitResult | None = None
    """The least-squares stage's result (correlated noise only)."""
    method: str = "lm"
    """The least-squares stage's optimiser."""

    @property
    def settlement(self):
        return self.profile.settlement(jnp.asarray(self.params))


def _passes(exp) -> tuple:
    """One experiment or several (passes over the same section) as a tuple."""
    passes = tuple(exp) if isinstance(exp, (tuple, list)) else (exp,)
    if not passes:
        raise ValueError("fit needs at least one record (Experiment)")
    return passes


def _loss_fn(passes, profile):
    """``loss(p)``: ``_loss`` over the passes (for callers outside ``fit``)."""
    data = tuple(e._data() for e in _passes(passes))
    return lambda p: _loss(p, data, profile)


def _stack(arrays):
    """One pass: its array; several: a tuple of them."""
    return arrays[0] if len(arrays) == 1 else tuple(arrays)


def fit(exp: Experiment | Sequence[Experiment], profile: AbstractProfile, *,
        noise: str | NoiseModel | Sequence[NoiseModel] | None = "correlated",
        start: RealArrayLike | None = None, grid: RealArrayLike | None = None,
        method: str = "lm", screen: str | None = "coarse",
        adam_steps: int = DEFAULT_ADAM_STEPS, adam_lr: float = 0.05,
        max_iter: int = DEFAULT_MAX_ITER, gtol: float = 1e-6, ftol: float = 1e-5,
        patience: int = 3, gls_rounds: int = DEFAULT_GLS_ROUNDS,
        lm_steps: int = DEFAULT_LM_STEPS, max_rejections: int | None = None,
        gls_starts: Callable[[np.ndarray], RealArrayLike] | None = None,
        progress: Callable[[str], object] | None = print) -> FitResult:
    """Fit ``profile``'s parameters to ``exp``'s record; see the module docstring.

    ``exp``: one ``Experiment``, or a sequence of them: several passes over the
    same section (different runs, speeds, vehicles), each with its own
    kinematics and noise levels, fitted with one settlement. ``noise``:
    ``"correlated"`` (default), ``"white"``, or a ``noise.NoiseModel`` (one per
    pass, as a sequence, for several; their levels are re-estimated).
    Least-squares stage: ``start`` (physical p) skips the multi-start grid;
    ``grid`` replaces the profile's default one. ``screen``: the resolution
    preset (``jaxtrack.resolution``) the grid is evaluated at, when it is
    coarser than the passes' own (a start only has to land in the right basin:
    "coarse" is 2.5x cheaper and within ~2 % of "paper"); None evaluates it at
    the passes' resolution. ``method``: ``"lm"`` (default) Levenberg-Marquardt
    on the residual, which converges in a few steps on a least-squares problem
    of a few parameters; ``"lbfgs"`` ``adam_steps`` Adam steps then L-BFGS with
    a zoom line search (optax), which needs one reverse-mode gradient rather
    than one forward-mode column per parameter and suits many parameters. It
    stops when the gradient's largest component (with respect to the
    unconstrained parameters) is below ``gtol``, or (LM) the Gauss-Newton
    model predicts a decrease below ``ftol`` relative, or (L-BFGS) the loss has
    changed by less than ``ftol`` (relative) ``patience`` iterations running, or (LM,
    when ``max_rejections`` is given) after that many rejected steps running, which
    counts as converged when the remaining predicted decrease is under half a unit of
    chi^2 (the optimum known to within a standard deviation);
    ``converged`` is False when ``max_iter`` iterations pass first. The default
    ftol is a change of 1e-5 n in chi^2 = n loss / (residual variance / P):
    under 0.1 for records of up to 10 000 samples, far inside the noise.
    Correlated noise then runs ``gls_rounds`` rounds of (estimate each pass's
    noise levels, at most ``lm_steps`` Levenberg-Marquardt steps on all passes'
    whitened residuals, stopped as above); ``converged`` is then the last
    round's (the least-squares stage's is ``white.converged``). ``gls_starts``: a function of the least-squares optimum
    (physical) giving other starts (k, n_params; physical) for the first GLS round: the
    GLS objective is evaluated at them and at the optimum in one vmapped batch, and LM
    starts from the lowest (starts outside the profile's bounds are left out). The
    least-squares and GLS objectives weigh the record differently, and where the GLS one
    has several basins (a short settlement deeper than the slab can follow) the least-
    squares optimum can lie in the wrong one; ``scan`` passes amplitudes and centres
    around it (``CosineProfile.basin_starts``). With several passes, ``predicted`` and
    ``measured`` are tuples (one array per pass) and ``noise`` a tuple of
    models.

    ``adam_lr`` is the Adam stage's learning rate (on the unconstrained
    parameters); ``progress`` is called with a line per stage (None: silent).

    Returns:
        A ``FitResult``: the optimum (SI), its standard deviations and covariance
        (Gauss-Newton at the optimum, under the noise model), the loss and its
        history, measured and predicted records, the noise model with its levels.
    """
    from .noise import NoiseModel, noise_model_for

    passes = _passes(exp)
    given = noise if isinstance(noise, (tuple, list)) else (noise,) * len(passes)
    for nm in given:
        if isinstance(nm, str) and nm not in NOISE_MODELS or not isinstance(nm, (str, NoiseModel)):
            raise ValueError(f"noise must be one of {', '.join(NOISE_MODELS)} or a NoiseModel "
                             f"(one per pass); got {nm!r}")
    if len(given) != len(passes):
        raise ValueError(f"noise: {len(given)} models for {len(passes)} passes")
    white_noise = all(isinstance(nm, str) and nm == "white" for nm in given)
    check_range("gls_rounds", gls_rounds, 1)
    check_range("lm_steps", lm_steps, 1)
    if not white_noise and any(e.band is not None for e in passes):
        raise ValueError("the correlated noise model whitens the full record and does not "
                         "combine with a band-pass (band): use noise='white' with a band")
    t_start = time.perf_counter()
    say = progress if progress is not None else (lambda *a, **k: None)
    if method not in ("lm", "lbfgs"):
        raise ValueError(f"method must be 'lm' or 'lbfgs'; got {method!r}")
    white, theta, at_theta = _fit_white(passes, profile, start=start, grid=grid, method=method,
                                 screen=screen, adam_steps=adam_steps, adam_lr=adam_lr,
                                 max_iter=max_iter, gtol=gtol, ftol=ftol, patience=patience,
                                 max_rejections=max_rejections, progress=progress)
    if white_noise:
        return white
    models = [noise_model_for(e) if isinstance(nm, str) else nm for e, nm in zip(passes, given)]
    for k, (e, m) in enumerate(zip(passes, models)):
        if m.n != e.record.n:
            raise ValueError(f"the noise model of pass {k + 1} has {m.n} samples; its record "
                             f"has {e.record.n}")
    residuals = [np.asarray(p_) - np.asarray(m_) for p_, m_ in
                 zip(_passes(white.predicted), _passes(white.measured))]
    measured = tuple(e.measured for e in passes)
    data, key = tuple(e._data() for e in passes), _profile_arg(profile)
    history, lm = list(white.history), None
    for k in range(gls_rounds):
        models = [m.estimate(r) for m, r in zip(models, residuals)]
        for j, m in enumerate(models):
            say(f"noise levels (round {k + 1}{'' if len(models) == 1 else f', pass {j + 1}'}): "
                f"irregularity x{m.irregularity_scale:.3g} of the PSD, sensor "
                f"{m.sensor_std:.3g} m/s^2")
        weigh = [_whitener(m) for m in models]
        kappa = _prior_weight(passes, [m.mean_variance for m in models])
        if k == 0 and gls_starts is not None:
            moved = _best_start(theta, gls_starts, profile, data, key, weigh, kappa, say)
            if moved is not None:
                theta, at_theta = moved, None
        lm = _levenberg_marquardt(
            theta, data, key, weigh=weigh, kappa=kappa, max_steps=lm_steps,
            gtol=0.0, ftol=ftol, say=say, phase="gls", history=history, at_theta=at_theta,
            max_rejections=max_rejections, rough_tol=lambda phi: 0.5)  # it is chi^2 / 2
        theta, residuals, at_theta = lm.theta, lm.residuals, lm.at_theta
        say(f"  GLS: objective {lm.trace[0]:.6g} -> {lm.trace[-1]:.6g} in {lm.steps} LM "
            f"steps ({lm.reason}): {profile.describe(profile.to_physical(theta))}")
    p = np.asarray(profile.to_physical(theta))
    # the estimate is the GLS's: its convergence is the fit's (white.converged keeps the
    # least-squares stage's, which may be cut short when it only supplies a start)
    converged = lm.converged
    cov = _covariance([_whitener(m)(J) for m, J in zip(models, lm.jacobians_physical(profile))],
                      lm.residuals, passes, models, lm.penalty_hessian_physical(profile))
    penalty = float(profile.penalty(jnp.asarray(p)))
    data_loss = float(np.mean([np.mean(r**2) / e.reference_power
                               for r, e in zip(residuals, passes)]))
    result = dataclasses.replace(
        white, params=p, std=np.sqrt(np.clip(np.diag(cov), 0.0, None)), cov=cov,
        loss=data_loss + penalty, data_loss=data_loss,
        residual_rms=float(np.sqrt(np.mean(np.concatenate(residuals) ** 2))),
        iterations=len(history), converged=bool(converged),
        reason=f"GLS: {lm.reason}", history=tuple(history),
        predicted=_stack([np.asarray(m) + r for m, r in zip(measured, residuals)]),
        noise=_stack(models), white=white, seconds=time.perf_counter() - t_start)
    say(f"GLS {'converged' if converged else 'NOT converged'}; residual RMS "
        f"{result.residual_rms:.4g} m/s^2")
    return result


def _best_start(theta, gls_starts, profile, data, key, weigh, kappa, say):
    """The lowest of ``gls_starts``' points under the GLS objective, unconstrained, if it is
    lower than ``theta``'s; else None. No per-start ``check_time_step`` (a static solve and
    an eigendecomposition, 0.35 s each on a scan window: as long as the batch itself): like
    LM's own trial points, a start the compiled run cannot take gives a non-finite
    objective, which is never the lowest."""
    p = np.asarray(profile.to_physical(jnp.asarray(theta)))
    P = np.asarray(gls_starts(p), float).reshape(-1, profile.n_params)
    Theta = [np.asarray(theta)]
    for q in P:
        try:
            Theta.append(np.asarray(profile.to_unconstrained(q)))
        except ValueError:  # outside the profile's bounds
            continue
    inside = len(Theta) - 1
    # one batch size whatever the bounds leave: padded with the optimum itself (argmin takes
    # the first of equal values), so every detection of a scan runs the same program
    Theta += [Theta[0]] * (len(P) - inside)
    phis = _objectives(np.stack(Theta), data, key, weigh, kappa)
    best = int(np.argmin(phis))
    say(f"GLS starts: {inside} of {len(P)} within bounds; objective "
        f"{phis[0]:.6g} at the least-squares optimum, {phis[best]:.6g} at the lowest")
    if best == 0:
        return None
    say(f"  starting from {profile.describe(profile.to_physical(jnp.asarray(Theta[best])))}")
    return Theta[best]


def _prior_weight(passes, variances):
    """kappa: the penalty's weight against 0.5 |whitened residual|^2, mean over passes of
    n P / (2 s^2), which for one pass with s^2 I noise turns the least-squares loss
    mean(r^2) / P + penalty into 0.5 |r / s|^2 + kappa penalty."""
    return float(np.mean([0.5 * e.record.n * e.reference_power / v
                          for e, v in zip(passes, variances)]))


@jax.jit
def _jacobian(theta, passes, *, profile):
    """Everything a Gauss-Newton step needs at ``theta`` (unconstrained), in one program
    per layout and profile: each pass's residual (n_i,) m/s^2 and its Jacobian
    (n_i, n_params) by forward mode (one column per parameter, batched), and the
    penalty's value, gradient and Hessian. The weighting (white or whitened by a
    noise model) is applied outside, so the least-squares and GLS stages and the
    covariance share this one compiled program."""
    profile = _unwrap(profile)

    def residuals(th):
        s = profile.settlement(profile.to_physical(th))
        r = tuple(_predict(d, s) - d.measured for d in passes)
        return r, r

    def penalty(th):
        return profile.penalty(profile.to_physical(th))

    J, r = jax.jacfwd(residuals, has_aux=True)(theta)
    return r, J, penalty(theta), jax.grad(penalty)(theta), jax.hessian(penalty)(theta)


def _white_weight(passes):
    """Per pass: r -> w r with 0.5 sum_i |w_i r_i|^2 = mean_i mean(r_i^2) / P_i, the
    least-squares loss's data term."""
    def weigh(e):
        w = math.sqrt(2.0 / (len(passes) * e.record.n * e.reference_power))
        return lambda x: w * x
    return [weigh(e) for e in passes]


def _whitener(model):
    """r (n,) or J (n, k) -> Sigma^(-1/2) r in the noise model's eigenbasis (numpy)."""
    Ut, inv_sd = model.eigvecs.T, 1.0 / np.sqrt(model.variances())
    return lambda x: (inv_sd if x.ndim == 1 else inv_sd[:, None]) * (Ut @ x)


@dataclasses.dataclass(frozen=True)
class _LMResult:
    theta: np.ndarray
    residuals: list  # raw (unweighted) residual of each pass at theta, m/s^2
    jacobians: list  # their Jacobians (n_i, n_params) with respect to theta
    trace: list  # objective at each accepted point
    steps: int
    converged: bool
    reason: str
    at_theta: tuple  # _jacobian's output at theta

    def _dp_dtheta(self, profile):
        return np.asarray(jax.jacfwd(profile.to_physical)(jnp.asarray(self.theta)))

    def jacobians_physical(self, profile):
        """The residuals' Jacobians with respect to the physical parameters: J_theta D^-1,
        D = dp/dtheta (the reparametrisation is a bijection)."""
        D = self._dp_dtheta(profile)
        return [np.linalg.solve(D.T, J.T).T for J in self.jacobians]

    def penalty_hessian_physical(self, profile):
        return np.asarray(jax.hessian(profile.penalty)(jnp.asarray(profile.to_physical(
            jnp.asarray(self.theta)))))


def _levenberg_marquardt(theta, passes, key, *, weigh, kappa, max_steps, gtol, ftol, say,
                         phase, history, damping=1e-3, at_theta=None,
                         max_rejections=None, rough_tol=None) -> _LMResult:
    """Minimise 0.5 sum_i |weigh_i(r_i(theta))|^2 + kappa penalty(theta), convergence-
    controlled: the Gauss-Newton system is solved here (numpy, n_params^2), one
    ``_jacobian`` evaluation per step. It stops when the largest gradient component is
    at most ``gtol``, when the undamped Gauss-Newton step predicts a decrease of at most
    ``ftol`` relative (the optimum at Gauss-Newton's quadratic accuracy), after
    ``max_steps`` steps, or when no damping makes a step that lowers the objective.
    Marquardt's diagonal damping is lowered (/3) after an accepted step. A step that does
    not lower the objective is backtracked: the objective at ``BACKTRACK`` fractions of it,
    one vmapped batch of plain runs (no Jacobian); the best is taken if it is lower and the
    damping raised to shorten the next step alike, else the damping is raised x16 and the
    step counts as rejected. Raising the damping alone (x4 from 1e-3) barely shortens a
    step, so each rejected trial, a Jacobian, repeated almost the same step: in scan
    windows of short, deep settlements the GLS objective is smooth (its Jacobian matches
    finite differences) but curved away from Gauss-Newton's quadratic past a third of the
    step, and LM stopped with a predicted decrease of 6 in chi^2 / 2 that a third of the
    step realised in half. ``max_rejections`` rejected steps running (if given) stop
    it; that counts as converged when the undamped step's predicted decrease is at most
    ``rough_tol(phi)``: the objective's change that is chi^2 / 2 = 0.5, an optimum known to
    within a standard deviation (None: never). ``at_theta``: ``_jacobian``'s output at
    ``theta`` if known (an earlier stage ended there: its ``_LMResult.at_theta``), which
    saves one evaluation."""
    profile = _unwrap(key)

    def evaluate(th, known=None):
        r, J, pen, g_pen, H_pen = (_jacobian(jnp.asarray(th), passes, profile=key)
                                   if known is None else known)
        r, J = [np.asarray(x) for x in r], [np.asarray(x) for x in J]
        rw = np.concatenate([w(x) for w, x in zip(weigh, r)])
        Jw = np.concatenate([w(x) for w, x in zip(weigh, J)])
        phi = 0.5 * float(rw @ rw) + kappa * float(pen)
        g = Jw.T @ rw + kappa * np.asarray(g_pen)
        H = Jw.T @ Jw + kappa * np.asarray(H_pen)
        return phi, g, H, (r, J, pen, g_pen, H_pen)

    def backtrack(th, step):
        phis = _objectives(th + np.outer(BACKTRACK, step), passes, key, weigh, kappa)
        k = int(np.argmin(phis))
        return BACKTRACK[k], phis[k]

    theta = np.asarray(theta, float)
    phi, g, H, raw = evaluate(theta, at_theta)
    if not math.isfinite(phi):
        raise FloatingPointError(f"the {phase} objective is non-finite at the start")
    lam, trace, steps, rejected = damping, [phi], 0, 0
    converged, reason = False, f"{max_steps} steps reached"
    while True:
        gmax = float(np.max(np.abs(g)))
        try:
            pred = 0.5 * float(g @ np.linalg.solve(H, g))
        except np.linalg.LinAlgError:
            pred = math.inf
        if gmax <= gtol:
            converged, reason = True, f"gradient <= gtol ({gtol:g})"
            break
        if 0.0 <= pred <= ftol * abs(phi):
            converged, reason = True, f"predicted decrease <= ftol ({ftol:g})"
            break
        if steps >= max_steps:
            break
        scale = np.diag(H) + 1e-12 * np.max(np.diag(H))
        step = -np.linalg.solve(H + lam * np.diag(scale), g)
        trial = evaluate(theta + step)
        steps += 1
        _log(history, say, len(history) + 1, phase, phi, gmax, profile, theta)
        if not (math.isfinite(trial[0]) and trial[0] < phi):
            t, phi_t = backtrack(theta, step)
            if phi_t < phi:
                step = t * step
                trial = evaluate(theta + step)
                # damping that shortens a Marquardt-scaled step about as much
                lam = max(4.0 * lam, 1.0 / t - 1.0) * 3.0  # /3 on acceptance below
        if math.isfinite(trial[0]) and trial[0] < phi:
            theta = theta + step
            phi, g, H, raw = trial
            trace.append(phi)
            lam /= 3.0
            rejected = 0
        else:
            lam *= 16.0
            rejected += 1
            if max_rejections is not None and rejected >= max_rejections:
                converged = rough_tol is not None and 0.0 <= pred <= rough_tol(phi)
                reason = (f"{rejected} damped steps running did not lower the objective "
                          f"(predicted decrease {pred:.3g})")
                break
            if lam > 1e12:
                reason = "no step lowers the objective"
                break
    return _LMResult(theta, raw[0], raw[1], trace, steps, converged, reason, raw)


# fractions of a rejected Levenberg-Marquardt step tried at once (one batch of plain runs)
BACKTRACK = (0.5, 0.25, 0.1, 0.03)


def _objectives(Theta, passes, key, weigh, kappa):
    """(k,) ``_levenberg_marquardt``'s objective at the points ``Theta`` (k, n_params;
    unconstrained), from one batch of plain runs; inf where it is not finite."""
    R, pens = _trial_residuals(jnp.asarray(Theta), passes, profile=key)
    R, pens = [np.asarray(x) for x in R], np.asarray(pens)
    phis = np.array([0.5 * sum(float(np.sum(w(x[i]) ** 2)) for w, x in zip(weigh, R))
                     + kappa * float(pens[i]) for i in range(len(pens))])
    return np.where(np.isfinite(phis), phis, np.inf)


@jax.jit
def _trial_residuals(Theta, passes, *, profile):
    """Each pass's residual (k, n_i) at the points ``Theta`` (k, n_params; unconstrained)
    and the penalty there (k,): one vmapped batch of plain runs."""
    profile = _unwrap(profile)

    def one(th):
        p = profile.to_physical(th)
        s = profile.settlement(p)
        return tuple(_predict(d, s) - d.measured for d in passes), profile.penalty(p)

    return jax.vmap(one)(Theta)


def _gls_solver(passes, profile, lm_steps):
    """LM on the passes' whitened residuals, compiled once per layout: the records, the
    noise models' arrays and the prior weight are arguments, so re-estimated levels,
    other records and other windows reuse the program.

    ``solve(theta, measured, Ut, inv_sd, kappa)``: one array per pass in each of the
    three tuples (``Ut`` the transposed eigenvectors of a pass's R, ``inv_sd`` the
    inverse standard deviations along them).
    """
    data = tuple(e._data() for e in _passes(passes))
    key = _profile_arg(profile)
    return lambda theta, measured, Ut, inv_sd, kappa: _gls_solve(
        theta, data, measured, Ut, inv_sd, kappa, profile=key, lm_steps=lm_steps)


@functools.partial(jax.jit, static_argnames=("lm_steps",))
def _gls_solve(theta, passes, measured, Ut, inv_sd, kappa, *, profile, lm_steps):
    profile = _unwrap(profile)

    def residual(th):
        s = profile.settlement(profile.to_physical(th))
        return jnp.concatenate([w * (U @ (_predict(d, s) - m)) for d, m, U, w in
                                zip(passes, measured, Ut, inv_sd)])

    def penalty(th):
        return profile.penalty(profile.to_physical(th))

    return levenberg_marquardt(residual, theta, lm_steps, penalty=penalty, weight=kappa)


def levenberg_marquardt(residual, theta0, steps, *, penalty=None, weight=1.0, damping=1e-3):
    """Minimise ``0.5 |residual(theta)|^2 + weight * penalty(theta)`` in ``steps`` steps.

    Gauss-Newton with Marquardt's diagonal damping, raised (x4) after a step that
    does not lower the objective (the step is then not taken) and lowered (/3)
    after one that does. A fixed number of steps and no Python control flow,
    so it runs under ``jit`` and ``vmap`` (a batch of fits in one program).
    Returns ``(theta, objective)``: the final point and the objective at the
    start of each step and at the end (steps + 1,).
    """
    theta0 = jnp.asarray(theta0)
    pen = (lambda th: jnp.zeros((), theta0.dtype)) if penalty is None else penalty

    def evaluate(th):
        J, r = jax.jacfwd(lambda t: (residual(t),) * 2, has_aux=True)(th)
        phi = 0.5 * r @ r + weight * pen(th)
        g = J.T @ r + weight * jax.grad(pen)(th)
        H = J.T @ J + weight * jax.hessian(pen)(th)
        return phi, g, H

    def body(carry, _):
        th, phi, g, H, lam = carry
        scale = jnp.diag(H) + 1e-12 * jnp.max(jnp.diag(H))
        step = -jnp.linalg.solve(H + lam * jnp.diag(scale), g)
        phi_n, g_n, H_n = evaluate(th + step)
        take = jnp.isfinite(phi_n) & (phi_n < phi)
        keep = lambda new, old: jnp.where(take, new, old)  # noqa: E731
        new = (keep(th + step, th), keep(phi_n, phi), keep(g_n, g), keep(H_n, H),
               jnp.where(take, lam / 3.0, lam * 4.0))
        return new, phi

    phi0, g0, H0 = evaluate(theta0)
    (th, phi, *_), trace = jax.lax.scan(body, (theta0, phi0, g0, H0, jnp.asarray(damping)),
                                        None, length=steps)
    return th, jnp.concatenate([trace, phi[None]])


def _screening(passes, data, screen):
    """The passes as the multi-start grid sees them, and whether any changed: at the
    preset ``screen`` where it is coarser than a pass's own resolution (a longer step, no
    more modes, not both equal), else as they are."""
    if screen is None:
        return data, False
    from .resolution import model_resolution

    out, changed = [], False
    for e, d in zip(passes, data):
        modes, dt = model_resolution(e.track, screen)
        counts = ((modes.rail, e.modes.rail), (modes.slab, e.modes.slab),
                  (modes.base, e.modes.base))
        coarser = dt >= e.dt and all(a <= b for a, b in counts) and (
            dt > e.dt or any(a < b for a, b in counts))
        out.append(dataclasses.replace(d, modes=modes, dt=dt) if coarser else d)
        changed |= coarser
    return tuple(out), changed


def _fit_white(passes, profile, *, start, grid, method, screen, adam_steps, adam_lr, max_iter,
               gtol, ftol, patience, progress, max_rejections=None) -> tuple:
    """The least-squares stage (multi-start, then LM or Adam + L-BFGS): ``fit(noise="white")``'s
    result, its unconstrained optimum (an optimum on a bound has no finite inverse of its
    physical parameters) and ``_jacobian``'s output there (None after L-BFGS)."""
    t_start = time.perf_counter()
    say = progress if progress is not None else (lambda *a, **k: None)
    lo, hi = profile.window
    for k, e in enumerate(passes):
        try:
            e.check_window((lo, hi), profile.shortest)
        except ValueError as err:
            raise ValueError(f"pass {k + 1}: {err}" if len(passes) > 1 else str(err)) from None
    check_range("max_iter", max_iter, 1)
    check_range("adam_steps", adam_steps, 0)
    for e in passes:
        e.reference_power  # noqa: B018 (raises if there is nothing to fit)
    data, key = tuple(e._data() for e in passes), _profile_arg(profile)

    if start is None:
        P = np.asarray(profile.grid() if grid is None else grid, float)
        screened, changed = _screening(passes, data, screen)
        at = f" at the {screen!r} resolution" if changed else ""
        say(f"multi-start: {P.shape[0]} starts in one vmap batch{at}")
        S, grid_loss = _scaled_starts(P, screened, profile, key)
        if at and not np.any(np.isfinite(grid_loss)):
            say("  every screening loss is non-finite: evaluating the starts at the passes' "
                "own resolution")
            S, grid_loss = _scaled_starts(P, data, profile, key)
        if not np.any(np.isfinite(grid_loss)):
            raise FloatingPointError("every multi-start loss is non-finite")
        best = int(np.nanargmin(grid_loss))
        p0 = S[best]
        say(f"  best start loss {grid_loss[best]:.4g} at its best scale: {profile.describe(p0)}")
    else:
        p0 = np.asarray(start, float)
        if p0.shape != (profile.n_params,):
            raise ValueError(f"start must have {profile.n_params} parameters "
                             f"({', '.join(profile.names)}); got shape {p0.shape}")
        P, grid_loss = p0[None, :], np.full(1, np.nan)
    theta0 = profile.to_unconstrained(p0)
    for e in passes:  # the compiled pieces below run traced, where simulate cannot check it
        e.check_time_step(profile.settlement(jnp.asarray(p0)))

    history = []
    if method == "lm":
        n_samples = sum(e.record.n for e in passes)
        lm = _levenberg_marquardt(theta0, data, key, weigh=_white_weight(passes), kappa=1.0,
                                  max_steps=max_iter, gtol=gtol, ftol=ftol, say=say, phase="lm",
                                  history=history, damping=START_DAMPING,
                                  max_rejections=max_rejections,
                                  # the loss at its optimum is the noise's: chi^2 / 2 = N / 2
                                  rough_tol=lambda phi: phi / n_samples)
        theta, converged, reason, it = lm.theta, lm.converged, lm.reason, lm.steps
        at_theta = lm.at_theta
        rs = lm.residuals
        cov = _covariance(lm.jacobians_physical(profile), rs, passes, (None,) * len(passes),
                          lm.penalty_hessian_physical(profile))
    else:
        at_theta = None
        theta, converged, reason, it = _lbfgs(theta0, data, key, history, say, profile,
                                              adam_steps=adam_steps, adam_lr=adam_lr,
                                              max_iter=max_iter, gtol=gtol, ftol=ftol,
                                              patience=patience)
        cov, rs = gauss_newton_covariance(passes, profile, np.asarray(profile.to_physical(theta)),
                                          return_residual=True)
        rs = _passes(rs)
    p = np.asarray(profile.to_physical(jnp.asarray(theta)))
    measured = [np.asarray(e.measured) for e in passes]
    penalty = float(profile.penalty(jnp.asarray(p)))
    data_loss = float(np.mean([np.mean(r**2) / e.reference_power for r, e in zip(rs, passes)]))
    final = data_loss + penalty
    result = FitResult(
        profile=profile, params=p, std=np.sqrt(np.clip(np.diag(cov), 0.0, None)), cov=cov,
        loss=final, data_loss=data_loss,
        residual_rms=float(np.sqrt(np.mean(np.concatenate(rs) ** 2))), iterations=it,
        converged=converged, reason=reason, start=p0, grid=P, grid_loss=grid_loss,
        history=tuple(history), predicted=_stack([m + r for m, r in zip(measured, rs)]),
        measured=_stack(measured), seconds=time.perf_counter() - t_start, method=method)
    say(f"{'converged' if converged else 'NOT converged'} after {it} iterations ({reason}); "
        f"loss {final:.4g}, residual RMS {result.residual_rms:.4g} m/s^2")
    return result, np.asarray(theta), at_theta


def _lbfgs(theta0, data, key, history, say, profile, *, adam_steps, adam_lr, max_iter, gtol,
           ftol, patience):
    """Adam warm-up then L-BFGS (optax): ``(theta, converged, reason, iterations)``."""
    it = 0
    theta = jnp.asarray(theta0)
    # strong types throughout: optax's initial state holds weakly typed scalars,
    # and a state whose types change between calls would recompile the step
    state = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)),
                         (optax.adam(adam_lr).init(theta), optax.lbfgs().init(theta)))
    converged, reason, still, last = False, f"max_iter ({max_iter}) reached", 0, None
    for k in range(adam_steps + max_iter):
        in_adam = k < adam_steps
        new_theta, new_state, value, g = _step(theta, state, in_adam, data, profile=key,
                                               adam_lr=float(adam_lr))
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
    return np.asarray(theta), converged, reason, it


def _log(history, say, it, phase, value, gmax, profile, theta):
    history.append((it, phase, value, gmax))
    say(f"  {it:4d} {phase:5s} loss {value:.6g}  |grad| {gmax:.3g}  "
        f"{profile.describe(profile.to_physical(theta))}")


@functools.partial(jax.jit, static_argnames=("adam_lr",))
def _step(theta, state, in_adam, passes, *, profile, adam_lr):
    """One step of either phase: Adam (warm-up) or L-BFGS with a zoom line search.

    Both share the value and gradient at the current point, which L-BFGS keeps
    in its state from the line search, so each iteration costs one gradient
    plus whatever extra points the line search tries. Compiled once per layout
    and profile (the passes are arguments).
    """
    profile = _unwrap(profile)

    def loss_theta(th):
        return _loss(profile.to_physical(th), passes, profile)

    adam, lbfgs = optax.adam(adam_lr), optax.lbfgs()
    adam_state, lbfgs_state = state
    value, g = optax.value_and_grad_from_state(loss_theta)(theta, state=lbfgs_state)

    def by_adam():
        updates, new = adam.update(g, adam_state, theta)
        return updates, (new, lbfgs_state)

    def by_lbfgs():
        updates, new = lbfgs.update(g, lbfgs_state, theta, value=value, grad=g,
                                    value_fn=loss_theta)
        return updates, (adam_state, new)

    updates, state = jax.lax.cond(in_adam, by_adam, by_lbfgs)
    return optax.apply_updates(theta, updates), state, value, g


def gauss_newton_covariance(exp, profile, p, *, noise=None, return_residual=False):
    """Covariance (SI) of the fitted physical parameters, from one pass or several.

    White noise (``noise`` None): with J the Jacobian of the residual (m/s^2)
    with respect to p, s^2 the residual variance on dof - n_p degrees of
    freedom (dof = n, or the band-pass rank: ``Experiment.residual_dof``) and H
    the Hessian of the penalty: cov = s^2 (J^T J + n P H / 2)^-1, P =
    mean(a_meas^2). For a plain least-squares fit (no penalty) this is the
    textbook s^2 (J^T J)^-1; the penalty term is its Gaussian-prior counterpart.

    With a ``noise.NoiseModel`` (levels estimated): J is the Jacobian of the
    whitened residual Sigma^(-1/2) r, and cov = (J^T J + n P H / (2 s0^2))^-1,
    s0^2 = tr(Sigma) / n: the covariance of generalised least squares, which
    includes the irregularity response and the sensor noise at their estimated
    levels, and not the uncertainty of those levels or any model error.

    Several passes (``exp`` and ``noise`` sequences): the passes' information
    adds, each whitened by its own noise (cov^-1 = sum_i J_i^T J_i / s_i^2 +
    kappa H, kappa = mean_i n_i P_i / (2 s_i^2)).

    Directions the data do not determine come out with infinite variance (NaN
    covariances) rather than a pseudo-inverse's 0. ``return_residual``: also
    the residual (a tuple of them for several passes).
    """
    passes = _passes(exp)
    noises = tuple(noise) if isinstance(noise, (tuple, list)) else (noise,) * len(passes)
    if len(noises) != len(passes):
        raise ValueError(f"noise: {len(noises)} models for {len(passes)} passes")
    p = jnp.asarray(p, float)
    Js, residuals = [], []
    for e, nm in zip(passes, noises):
        def residual(q, e=e, nm=nm):
            r = e.residual(profile.settlement(q))
            return (r if nm is None else nm.whiten(r)), r

        J, r = jax.jacfwd(residual, has_aux=True)(p)
        Js.append(np.asarray(J))
        residuals.append(np.asarray(r))
    cov = _covariance(Js, residuals, passes, noises, np.asarray(jax.hessian(profile.penalty)(p)))
    return (cov, _stack(residuals)) if return_residual else cov


def _covariance(Js, residuals, passes, noises, H_pen):
    """``gauss_newton_covariance`` from each pass's Jacobian (with respect to p; of the
    whitened residual where the pass has a noise model) and raw residual."""
    k = Js[0].shape[1]
    A, weights = np.zeros((k, k)), []
    for J, r, e, nm in zip(Js, residuals, passes, noises):
        n = J.shape[0]
        if nm is None:
            dof = getattr(e, "residual_dof", n)
            if dof <= k:
                raise ValueError(f"the residual has {dof} independent values, not more than "
                                 f"the {k} parameters: widen the band (band) or fit fewer "
                                 "parameters")
            s2 = float(r @ r) / (dof - k)
        else:
            s2 = 1.0
        A += J.T @ J / s2
        weights.append(0.5 * n * e.reference_power / (s2 if nm is None else nm.mean_variance))
    A += float(np.mean(weights)) * H_pen
    w, V = np.linalg.eigh(0.5 * (A + A.T))
    good = w > 1e-12 * max(w.max(), 0.0)
    cov = (V[:, good] / w[good]) @ V[:, good].T
    undetermined = np.any(np.abs(V[:, ~good]) > 1e-8, axis=1)
    cov[undetermined, :] = np.nan  # no correlation either
    cov[:, undetermined] = np.nan
    cov[undetermined, undetermined] = np.inf
    return cov


def synthesize(settlement: AbstractSettlement, *, speed: float, key: KeyLike | None = None,
               x0: float = DEFAULT_X0, duration: float | None = None,
               rate: float = DEFAULT_RATE, noise: float = 0.0,
               irregularity: Profile | None = None, track: Track | None = None,
               vehicle: Vehicle | None = None, modes: ModeCounts | None = None,
               dt: float = DEFAULT_DT, contact: ContactLaw | None = None,
               sensor_offset: float = 0.0, with_position: bool = True,
               lead_in: float = 0.0, acceleration: float = 0.0) -> Record:
    """A synthetic record from the model: what a twin experiment fits.

    The model runs with ``contact`` (default exact, the paper's law); the record
    is sampled at ``rate`` Hz and gets Gaussian noise of standard deviation
    ``noise`` times the clean signal's RMS. ``duration`` defaults to until the
    rear wheelset is 20 m past the section (within the track). ``lead_in`` (m):
    the simulation starts that much before ``x0`` (rounded to whole samples) and
    the record begins at ``x0``, as a record cut from a longer run does: with an
    ``irregularity``, the vehicle's start from rest on the irregular rail is a
    transient of the size of the irregularity response itself, and a lead-in
    of about 100 m lets it die out. The track must reach back that far.
    ``acceleration`` (m/s^2, negative: braking) is constant over the whole run,
    lead-in included; ``speed`` is the speed at ``x0``.

    Args:
        settlement: the settlement profile the record is made over.
        speed: m/s at ``x0``.
        key: a PRNG key for the noise (needed when ``noise > 0``).
        x0: m, the leading wheelset at the first sample.
        duration: s (default above).
        rate: Hz, the sampling rate.
        noise: the noise's standard deviation as a fraction of the clean RMS.
        irregularity: a rail irregularity profile (m), or None.
        track: default ``Track()``.
        vehicle: default ``Vehicle()``.
        modes: the modal resolution (default ``track.default_modes()``).
        dt: s, the time step.
        contact: the subgrade law (default ``ExactContact()``).
        sensor_offset: m, forward + of the car-body centre, where the accelerometer sits.
        with_position: give the record its ``position_m`` column.
        lead_in: m run before ``x0``.
        acceleration: m/s^2, constant.

    Returns:
        A ``Record`` (``time_s`` from 0, ``carbody_acc_m_s2``, ``position_m``).
    """
    track = Track() if track is None else track
    vehicle = Vehicle() if vehicle is None else vehicle
    check_on_track(settlement, track)
    check_range("speed", speed, 0.0, lo_open=True, unit="m/s")
    check_range("rate", rate, 0.0, lo_open=True, unit="Hz")
    check_range("noise", noise, 0.0, unit="(fraction of the signal RMS)")
    check_range("acceleration", acceleration, unit="m/s^2")
    acc = float(acceleration)
    rear = float(vehicle.bogie_distance + vehicle.wheelbase)
    if duration is None:
        hi = float(settlement.section[1])
        distance = hi + CLEARANCE + rear - x0
        disc = speed**2 + 2.0 * acc * distance
        if disc <= 0.0:
            raise ValueError(f"acceleration = {acc:g} m/s^2: the train would stop before its "
                             "rear wheelset leaves the section; give a duration or less braking")
        duration = distance / speed if acc == 0.0 else (math.sqrt(disc) - speed) / acc
        # the model runs one step past the last sample (Experiment.duration)
        plan = plan_run(track, vehicle, x0=x0, speed=speed, dt=dt, duration=duration, check=False,
                        acceleration=acc)
        duration = min(duration, plan.longest - dt)
    check_range("duration", duration, 0.0, lo_open=True, unit="s")
    section = getattr(settlement, "section", None)
    if section is not None:
        rear_end = x0 + _travel(speed, acc, 0.0, float(duration)) - rear
        if float(section[0]) < x0 or float(section[1]) > rear_end:
            raise ValueError(
                f"the record would not cover the section [{float(section[0]):g}, "
                f"{float(section[1]):g}] m: every wheelset crosses only [{x0:g}, "
                f"{rear_end:.4g}] m (x0, duration and the track end limit it)")
    check_range("lead_in", lead_in, 0.0, unit="m")
    n = int(math.floor(duration * rate + 1e-9)) + 1
    n_lead = int(round(lead_in / speed * rate))
    t = np.arange(n) / rate
    t_model = np.arange(n_lead + n) / rate
    t_lead = n_lead / rate
    v_start = speed - acc * t_lead
    if v_start <= 0.0:
        raise ValueError(f"lead_in: with acceleration {acc:g} m/s^2 the train would have to "
                         f"start from rest or reverse {lead_in:g} m before x0")
    start = x0 - _travel(v_start, acc, 0.0, t_lead)
    draft = Record(time=t_model, acc=np.zeros(t_model.size), source="synthetic record")
    exp = Experiment.from_record(draft, speed=v_start, x0=start, track=track, vehicle=vehicle,
                                 modes=modes, dt=dt,
                                 contact=ExactContact() if contact is None else contact,
                                 sensor_offset=sensor_offset, irregularity=irregularity,
                                 acceleration=acc)
    clean = np.asarray(exp._model(settlement))[n_lead:]
    if noise > 0.0:
        if key is None:
            raise ValueError("noise > 0 needs a PRNG key (key=jax.random.PRNGKey(seed))")
        sigma = noise * float(np.sqrt(np.mean(clean**2)))
        clean = clean + sigma * np.asarray(jax.random.normal(key, (n,), dtype=jnp.float64
                                                             if jax.config.jax_enable_x64
                                                             else jnp.float32))
    return Record(time=t, acc=clean,
                  position=x0 + _travel(speed, acc, 0.0, t) if with_position else None,
                  source="synthetic record")
