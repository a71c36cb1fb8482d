"""The experiment: a measured record and the forward model it is compared with.

``Experiment`` is the model on the record's time grid: settlement in, car-body
acceleration at the sensor at the measured times out (optionally band-passed),
compared with the record in the complement of the accelerometer's bias
(``jaxtrack.inference.bias``).
``Pass`` is one experiment as the compiled fit sees it (data as leaves, layout as
static fields); ``predict`` and ``loss`` are the forward model and the
least-squares loss on passes; ``synthesize`` makes a record from the model, what a
twin experiment fits.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._pytree import check_range, pytree_dataclass, static
from ..acquisition import Filter
from ..acquisition import apply as apply_filters
from ..contact import ExactContact, SmoothContact
from ..dynamics import CLEARANCE, DEFAULT_DT, DEFAULT_X0, END_TOLERANCE, plan_run, simulate, travel
from ..fixed_point import RESULTS
from ..modal import ModeCounts
from ..record import Record, speed_range
from ..scenario import Scenario
from ..settlement import MirroredSettlement, check_on_track
from ..track import Track
from ..vehicle import AbstractVehicle, Vehicle
from . import bias as _bias

if TYPE_CHECKING:
    from .._types import ArrayLike, KeyLike, Profile, RealArrayLike
    from ..contact import ContactLaw
    from ..settlement import AbstractSettlement

__all__ = ["DEFAULT_RATE", "Experiment", "synthesize"]

DEFAULT_RATE = 500.0  # Hz, a common sampling rate of car-body accelerometers


def bandpass(y, rate, band):
    """Zero-phase brick-wall band-pass by FFT (linear in y, so exact gradients)."""
    lo, hi = band
    n = y.shape[-1]
    f = np.fft.rfftfreq(n, 1.0 / rate)
    keep = jnp.asarray((f >= lo) & (f <= hi), dtype=y.dtype)
    return jnp.fft.irfft(jnp.fft.rfft(y - jnp.mean(y, axis=-1, keepdims=True)) * keep, n)


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A record and the model it is compared with.

    ``sensor_offset`` (m, forward +) is where the accelerometer sits on the car
    body relative to its centre (pitch adds ``offset * pitch acceleration``); a
    several-channel record (``Record.n_channels``) has one offset per channel, and the
    model and record are compared as one vector, channel after channel, under one
    likelihood (the noise model's cross-covariance between the channels).
    ``band`` (Hz) band-passes both series before they are compared; it needs a
    uniformly sampled record. ``filters`` (``acquisition.Filter``) are the acquisition's,
    applied to the model as the record had them. ``bias`` (``bias.BIAS_MODELS``) is the accelerometer's
    bias the comparison profiles out (a bias drifting linearly by default; none with a
    band-pass, which removes the mean itself). The model follows the record's smoothed
    positions (``Record.kinematics``: speed, x0, acceleration and jerk at the first
    sample); without positions it runs at the given constant speed. A pass towards
    decreasing chainage (positions that fall) runs in its mirror ``x = mirror - chainage``
    (``Record.mirrored``), where it runs forwards: the record, ``x0``, the motion and the
    track are in that coordinate, settlements and ``coverage`` in the line's chainage, so
    passes in both directions fit one settlement. Build with ``Experiment.from_record``.
    """

    record: Record
    """The measured record the model is compared with."""
    speed: float
    """m/s, the leading wheelset's speed at the first sample."""
    x0: float
    """m, leading wheelset at the first sample."""
    track: Track
    """The model's track."""
    vehicle: AbstractVehicle
    """The model's vehicle (one car or a train)."""
    modes: ModeCounts
    """Its modal resolution."""
    dt: float
    """s, its time step."""
    contact: ContactLaw
    """Its subgrade law (a smooth one: the fit differentiates it)."""
    sensor_offset: float | tuple[float, ...] = 0.0
    """m, forward +: where the accelerometer sits on the car body relative to its centre (pitch
    adds ``offset * pitch acceleration``); one per channel of a several-channel record."""
    sensor_car: int = 0
    """The car carrying the accelerometer (a train's leading car is 0)."""
    band: tuple | None = None
    """(lo, hi) Hz: both series are band-passed to it before they are compared (None: not
    band-passed); it needs a uniformly sampled record."""
    irregularity: Profile | None = None
    """A known rail irregularity (m) the model runs over."""
    acceleration: float = 0.0
    """m/s^2 of the leading wheelset at the first sample."""
    jerk: float = 0.0
    """m/s^3, the rate of change of its acceleration."""
    bias: str = _bias.DEFAULT_BIAS
    """The accelerometer's bias profiled out of the comparison (``bias.BIAS_MODELS``)."""
    filters: tuple = ()
    """The acquisition's filters (``acquisition.Filter``), applied to the model as the record
    had them; they need a uniformly sampled record."""
    mirror: float | None = None
    """m: a pass towards decreasing chainage, run in the model's coordinate ``x = mirror -
    chainage``; None: one towards increasing chainage, ``x`` the chainage."""

    @classmethod
    def from_record(cls, record, *, speed=None, x0=None, track=None, vehicle=None, modes=None,
                    dt=DEFAULT_DT, contact=None, sensor_offset=0.0, sensor_car=0, band=None,
                    irregularity=None, acceleration=None, bias=None, filters=(), mirror=None):
        """The experiment of ``record``. A record whose positions fall is a pass towards
        decreasing chainage, mirrored about ``mirror`` (m; default its first plus its last
        position, which keeps the model on the stretch of track the record covers: the
        track, and a given ``x0`` (chainage), are then in the mirrored coordinate)."""
        track = Track() if track is None else track
        if record.runs_backwards:
            if mirror is None:
                mirror = record.mirror_point
            record = record.mirrored(float(mirror))
            x0 = None if x0 is None else float(mirror) - float(x0)
        elif mirror is not None:
            raise ValueError(f"mirror: {record.source}'s positions rise (a pass towards "
                             "increasing chainage); only a pass whose positions fall is mirrored")
        vehicle = Vehicle() if vehicle is None else vehicle
        if not isinstance(vehicle, AbstractVehicle):
            raise ValueError(f"vehicle must be an AbstractVehicle (a Vehicle or a Train); got "
                             f"{type(vehicle).__name__}")
        speed, x0, acc, jerk = record.kinematics(speed, x0)
        if acceleration is not None:  # a record without positions: the given braking
            if record.position is not None:
                raise ValueError("acceleration comes from the record's position_m column; "
                                 "give it only for a record without positions")
            acc = float(acceleration)
        check_range("speed", speed, 0.0, lo_open=True, unit="m/s")
        sensor_offset = _sensor_offsets(record, sensor_offset)
        for offset in np.atleast_1d(sensor_offset):
            vehicle.check_sensor(float(offset), sensor_car)
        if band is not None:
            lo, hi = (float(v) for v in band)
            if not record.is_uniform():
                raise ValueError("band-pass (band) needs a uniformly sampled record; the time "
                                 f"steps of {record.source} vary")
            nyq = 0.5 * (record.n - 1) / float(record.elapsed[-1])
            check_range("band[0]", lo, 0.0, unit="Hz")
            check_range("band[1]", hi, lo, nyq, lo_open=True, unit="Hz")
            band = (lo, hi)
        if bias is None:
            bias = "none" if band is not None else _bias.DEFAULT_BIAS
        _bias.bias_count(bias)
        if band is not None and bias != "none":
            raise ValueError(f"bias={bias!r} does not combine with a band-pass (band), which "
                             "removes the record's mean itself: give bias='none' with a band")
        filters = tuple(filters)
        if filters:
            if not all(isinstance(f, Filter) for f in filters):
                raise ValueError("filters must be acquisition.Filter objects; got "
                                 f"{[type(f).__name__ for f in filters]}")
            if not record.is_uniform():
                raise ValueError(f"the acquisition's filters need a uniformly sampled record; "
                                 f"the time steps of {record.source} vary")
            rate = (record.n - 1) / float(record.elapsed[-1])
            for f in filters:
                f.check_rate(rate)
        record.check_no_gaps()
        exp = cls(record=record, speed=float(speed), x0=float(x0), track=track,
                  vehicle=vehicle, modes=track.default_modes() if modes is None else modes,
                  dt=float(dt), contact=SmoothContact() if contact is None else contact,
                  sensor_offset=sensor_offset, sensor_car=int(sensor_car), band=band,
                  irregularity=irregularity,
                  acceleration=acc, jerk=jerk, bias=bias, filters=filters,
                  mirror=None if mirror is None else float(mirror))
        exp.check_on_track()
        return exp

    @property
    def duration(self) -> float:
        return float(self.record.elapsed[-1]) + self.dt

    @property
    def _rear_offset(self) -> float:
        return self.vehicle.wheelset_span

    @property
    def coverage(self):
        """(lo, hi) m: the stretch every wheelset crosses during the record.

        A settlement inside it is entered by the leading wheelset after the first
        sample and left by the rear one before the last. In the line's chainage (for a
        mirrored pass too).
        """
        lo = self.x0
        hi = float(self.position_at(float(self.record.elapsed[-1]))) - self._rear_offset
        return (lo, hi) if self.mirror is None else (self.mirror - hi, self.mirror - lo)

    def chainage(self, x: RealArrayLike) -> RealArrayLike:
        """The line's chainage (m) of the model's ``x`` (m), or the model's ``x`` of a
        chainage: the same map both ways (a mirror is its own inverse)."""
        return x if self.mirror is None else self.mirror - x

    def position_at(self, t: RealArrayLike) -> jax.Array:
        """m, the leading wheelset at ``t`` s after the first sample."""
        return self.x0 + travel(self.speed, self.acceleration, self.jerk, t)

    @property
    def speed_range(self):
        """(lowest, highest) m/s of the leading wheelset over the record."""
        return speed_range(self.record.elapsed, self.speed, self.acceleration, self.jerk)

    def check_on_track(self) -> None:
        """Raise unless the model runs on its track, moving forward, throughout the record."""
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
        ``settlement`` (``stability.check_time_step``); the fit's compiled pieces cannot."""
        from ..stability import check_time_step

        check_time_step(_scenario(self.as_pass(), settlement), modes=self.modes, dt=self.dt)

    def _model(self, settlement):
        return _model_acc(self.as_pass(), settlement)

    @property
    def bias_count(self) -> int:
        """The bias terms profiled out: 0, 1 or 2."""
        return _bias.bias_count(self.bias)

    @property
    def channels(self) -> int | None:
        """The record's accelerometer channels (None: one, ``acc`` (n,))."""
        return self.record.n_channels

    @functools.cached_property
    def bias_basis(self) -> np.ndarray:
        """(values, bias terms) orthonormal columns spanning the bias terms at the record's
        times, one block per channel."""
        return _bias.bias_basis(self.record.elapsed, self.bias_count, self.channels)

    def project(self, x: ArrayLike) -> ArrayLike:
        """``x`` (values,) or (values, k) in the complement of the bias terms (what the fit compares)."""
        return _bias.project(self.bias_basis, x) if self.bias_count else x

    def as_pass(self) -> Pass:
        """This experiment as the compiled fit sees it (see ``Pass``)."""
        f = functools.partial(jnp.asarray, dtype=float)
        measured = f(self.measured)
        # the power's own check (nothing to fit) is fit's, not the forward model's
        # the static fields key the compiled programs: a run's length as whole steps (a
        # window's last elapsed time differs from another's by round-off, which would
        # compile the fit again for every window), the rate only where a band-pass uses it
        steps = math.ceil(self.duration / self.dt - 1e-9)
        return Pass(self.track, self.vehicle, self.contact, self.irregularity, f(self.speed),
                     f(self.x0), f(self.acceleration), f(self.jerk), f(self.sensor_offset),
                     f(self.record.elapsed), measured,
                     jnp.mean(f(self.project(np.asarray(measured))) ** 2), f(self.bias_basis),
                     modes=self.modes, dt=self.dt, duration=steps * self.dt, band=self.band,
                     sensor_car=self.sensor_car,
                     rate=1.0 if self.band is None and not self.filters else self.rate,
                     filters=self.filters, about=f(0.0 if self.mirror is None else self.mirror),
                     mirrored=self.mirror is not None)

    @property
    def rate(self) -> float:
        """Hz, the record's mean sampling rate."""
        return (self.record.n - 1) / float(self.record.elapsed[-1])

    @property
    def residual_dof(self) -> int:
        """Independent values in a residual: n less the bias terms, or the rank of the
        band-pass projection.

        The band-pass keeps a subspace of the record (two real dimensions per kept
        frequency, one at the Nyquist frequency, none at 0 Hz since the mean is
        removed); a residual variance estimated over all n samples would be too
        small by that rank over n.
        """
        n, per = self.record.n, self.channels or 1
        if self.band is None:
            return per * (n - self.bias_count)
        rate = (n - 1) / float(self.record.elapsed[-1])
        f = np.fft.rfftfreq(n, 1.0 / rate)
        keep = (f >= self.band[0]) & (f <= self.band[1])
        weight = np.full(f.size, 2)
        weight[0] = 0
        if n % 2 == 0:
            weight[-1] = 1
        return per * int(np.sum(weight[keep]))

    def _filter(self, y):
        return y if self.band is None else bandpass(y, self.rate, self.band)

    def predict(self, settlement: AbstractSettlement) -> Float[Array, " values"]:
        """Model car-body acceleration (m/s^2) at the record's times, band-passed if asked
        (channel after channel for several)."""
        return predict(self.as_pass(), settlement)  # what the compiled fit computes

    @property
    def measured(self):
        return self._filter(jnp.asarray(self.record.acc)).reshape(-1)

    def residual(self, settlement: AbstractSettlement) -> Float[Array, " values"]:
        return self.predict(settlement) - self.measured

    @property
    def reference_power(self) -> float:
        """mean(a_meas^2) (m^2/s^4) with the bias terms taken out, the loss's normaliser."""
        power = float(np.mean(self.project(np.asarray(self.measured)) ** 2))
        if power <= 0.0:
            raise ValueError(f"{self.record.source}: the measured acceleration is identically "
                             "zero (in the band); there is nothing to fit")
        return power


@pytree_dataclass
class Pass:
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
    sensor_offset: jnp.ndarray  # m: () for one channel, (channels,) for several
    elapsed: jnp.ndarray  # (n,) s from the first sample
    measured: jnp.ndarray  # (values,) m/s^2, band-passed if asked, channel after channel
    power: jnp.ndarray  # mean(measured^2) with the bias terms out, the loss's normaliser
    bias_basis: jnp.ndarray  # (values, bias terms) orthonormal: what the comparison profiles out
    about: jnp.ndarray = 0.0  # m, a mirrored pass's model x = about - chainage
    modes: ModeCounts = static(None)
    dt: float = static(DEFAULT_DT)
    duration: float = static(1.0)  # s the model runs
    band: tuple | None = static(None)
    rate: float = static(1.0)  # Hz, for the band-pass and the filters
    sensor_car: int = static(0)
    filters: tuple = static(())  # the acquisition's (acquisition.Filter)
    mirrored: bool = static(False)  # a pass towards decreasing chainage (Experiment.mirror)


def _scenario(d: Pass, settlement) -> Scenario:
    if d.mirrored:  # the settlement in the line's chainage, as the mirrored pass meets it
        settlement = MirroredSettlement(settlement, d.about)
    return Scenario(d.track, d.vehicle, settlement, speed=d.speed, contact=d.contact,
                    irregularity=d.irregularity, x0=d.x0, acceleration=d.acceleration,
                    jerk=d.jerk)


def _model_acc(d: Pass, settlement):
    """Model car-body acceleration at the sensor, at the record's times: (n,), or
    (channels, n) at each of several sensors."""
    # throw=False: every parameter here was checked when its object was built, and the
    # run-time checks that throw would add are host callbacks, which keep the fit's
    # programs out of the persistent compilation cache (5 s of compilation each, every
    # process). A traced value out of range still cannot pass silently: it gives NaN,
    # which fit refuses.
    r = simulate(_scenario(d, settlement), modes=d.modes, dt=d.dt, duration=d.duration,
                 throw=False)
    def at(offset):
        return jnp.interp(d.elapsed, r.t, r.carbody_acc_at(offset, d.sensor_car))

    acc = at(d.sensor_offset) if jnp.ndim(d.sensor_offset) == 0 else jax.vmap(at)(
        d.sensor_offset)
    return jnp.where(r.result == RESULTS.invalid_input, jnp.nan, acc)


def predict(d: Pass, settlement):
    """The model as the pass's record holds it: (values,), channel after channel."""
    y = apply_filters(d.filters, _model_acc(d, settlement), d.rate)
    return (y if d.band is None else bandpass(y, d.rate, d.band)).reshape(-1)


def _sensor_offsets(record, sensor_offset):
    """The sensor offset(s) as the record's channels need them: a float for one channel, a
    tuple of floats (one per channel) for several."""
    given = np.asarray(sensor_offset, float)
    if record.n_channels is None:
        if given.ndim != 0:
            raise ValueError(f"sensor_offset: {record.source} has one acceleration channel, so "
                             f"one offset (m); got {given.tolist()}")
        return float(given)
    if given.shape != (record.n_channels,):
        raise ValueError(f"sensor_offset: {record.source} has {record.n_channels} acceleration "
                         f"channels, so one offset (m) per channel; got {given.tolist()}")
    return tuple(float(v) for v in given)


def loss(p, passes, profile):
    """mean over passes of mean(r^2) / mean(a_meas^2), plus the penalty (r with the bias
    terms profiled out)."""
    s = profile.settlement(p)
    data = sum(jnp.mean(_bias.project(d.bias_basis, predict(d, s) - d.measured) ** 2) / d.power
               for d in passes)
    return data / len(passes) + profile.penalty(p)


def passes_of(exp) -> tuple:
    """One experiment or several (passes over the same section) as a tuple."""
    passes = tuple(exp) if isinstance(exp, (tuple, list)) else (exp,)
    if not passes:
        raise ValueError("fit needs at least one record (Experiment)")
    return passes


def loss_fn(passes, profile):
    """``loss(p)``: ``loss`` over the passes (for callers outside ``fit``)."""
    data = tuple(e.as_pass() for e in passes_of(passes))
    return lambda p: loss(p, data, profile)


def stack(arrays):
    """One pass: its array; several: a tuple of them."""
    return arrays[0] if len(arrays) == 1 else tuple(arrays)


def synthesize(settlement: AbstractSettlement, *, speed: float, key: KeyLike | None = None,
               x0: float = DEFAULT_X0, duration: float | None = None,
               rate: float = DEFAULT_RATE, noise: float = 0.0,
               irregularity: Profile | None = None, track: Track | None = None,
               vehicle: AbstractVehicle | None = None, modes: ModeCounts | None = None,
               dt: float = DEFAULT_DT, contact: ContactLaw | None = None,
               sensor_offset: float = 0.0, sensor_car: int = 0, with_position: bool = True,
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
        noise: the noise's standard deviation as a fraction of the clean RMS (over every
            channel: one level for all).
        irregularity: a rail irregularity profile (m), or None.
        track: default ``Track()``.
        vehicle: default ``Vehicle()``.
        modes: the modal resolution (default ``track.default_modes()``).
        dt: s, the time step.
        contact: the subgrade law (default ``ExactContact()``).
        sensor_offset: m, forward + of the car-body centre, where the accelerometer sits;
            a sequence of them: a several-channel record, one channel per offset.
        sensor_car: the car carrying it (a train's leading car is 0).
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
    rear = vehicle.wheelset_span
    if duration is None:
        if getattr(settlement, "section", None) is None:
            raise ValueError(f"duration: a {type(settlement).__name__} has no section for the "
                             "record to run past; give the duration (s)")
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
        rear_end = x0 + travel(speed, acc, 0.0, float(duration)) - rear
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
    start = x0 - travel(v_start, acc, 0.0, t_lead)
    shape = (t_model.size,) if np.ndim(sensor_offset) == 0 else (len(sensor_offset), t_model.size)
    draft = Record(time=t_model, acc=np.zeros(shape), source="synthetic record")
    exp = Experiment.from_record(draft, speed=v_start, x0=start, track=track, vehicle=vehicle,
                                 modes=modes, dt=dt,
                                 contact=ExactContact() if contact is None else contact,
                                 sensor_offset=sensor_offset, sensor_car=sensor_car,
                                 irregularity=irregularity,
                                 acceleration=acc)
    clean = np.asarray(exp._model(settlement))[..., n_lead:]
    if noise > 0.0:
        if key is None:
            raise ValueError("noise > 0 needs a PRNG key (key=jax.random.PRNGKey(seed))")
        # one level for every channel (accelerometers of one kind), as the noise model has it
        sigma = noise * float(np.sqrt(np.mean(clean**2)))
        clean = clean + sigma * np.asarray(jax.random.normal(key, clean.shape,
                                                             dtype=jnp.float64
                                                             if jax.config.jax_enable_x64
                                                             else jnp.float32))
    return Record(time=t, acc=clean,
                  position=x0 + travel(speed, acc, 0.0, t) if with_position else None,
                  source="synthetic record")
