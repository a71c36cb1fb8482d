"""Scan a line: find and size every settlement in a long car-body acceleration record.

The record (``time_s``, ``carbody_acc_m_s2``, ``position_m``, uniformly sampled,
any length, speed drifting) is read in windows of ``n`` samples, one starting at
every sample. Four stages:

1. **Templates.** The model's response at the sensor to one cosine settlement
   of ``TEMPLATE_AMPLITUDE``, the vehicle starting ``LEAD`` m before its centre,
   for each wavelength on a grid and each speed of a grid covering the record's
   (bins ``SPEED_BIN`` wide): one vmapped batch of runs, one compiled program,
   sharded over devices like ``sweep``. The track is invariant under moves by
   whole slabs, so one batch serves every window of the line.
2. **Noise.** The correlated-noise model of ``jaxtrack.inference.noise`` (the car-body
   response to the Chinese high-speed irregularity, linearised model, plus white
   sensor noise) on a window's samples, for each noise bin (``NOISE_SPEED_BIN``
   wide, finer than the templates'): its spectrum the mixture over the speeds its
   windows run at. (At the bin's centre speed alone, a window a little faster
   holds irregularity response past the centre's band edge, where that model has
   sensor noise alone; whitened, it made the statistic peak there: four times the
   stated false alarms on simulated line.) Its two levels are
   estimated by maximum likelihood over the record's non-overlapping windows,
   then again over those clear of every detection.
3. **Detection.** In a window ``y`` whose speed falls in bin ``b``, the
   likelihood-ratio statistic (twice the log of the ratio) of "a settlement of
   template ``m`` scaled by ``c >= 0``" against the settlement-free model (the
   model's response is then nil), under the noise covariance ``Sigma``,
   maximised over ``c``, is
   ``LR = max(0, m' Sigma^-1 y)^2 / (m' Sigma^-1 m)``: a matched filter, computed
   for every window at once as a correlation of the record with ``Sigma^-1 m``
   (FFT, in chunks: memory is bounded by the chunk, not the record). The
   statistic along the line is the largest over the wavelengths; a window's
   settlement centre is ``LEAD`` ahead of its leading wheelset's first position.
   Detections are found greedily: the highest window above the threshold is
   fitted (``fitting.fit``, cosine by default, correlated noise: honest
   uncertainties; on the record's samples around it, started from its template)
   and the fitted settlement's response over the window is taken out of the
   record; the windows it overlaps are evaluated again, until none is above.
   Taking each out removes its side lobes (a template moved by the bogie distance
   still matches a settlement's response in part). A peak at a detection's place
   (within half their wavelengths) is what the model could not take out, not a
   settlement of its own; so is one within a window's reach of it that is under the
   threshold once the most the detection can have left there is taken from it:
   the matched filter is linear in the record (its square root statistic, the positive
   part, subadditive), so what is left adds to the noise's own peak by at most its
   whitened size, ``FIT_ERROR`` (``TEMPLATE_ERROR``
   for a scaled template) times the detection's square-root statistic. Without fits
   (``fit_detections=False``, and in the first round, which only finds where the
   noise levels must not be estimated) the scaled template is taken out instead.
4. **Threshold.** The threshold is the statistic's peak height that
   settlement-free line exceeds ``false_alarm_rate`` times per km: estimated from
   records drawn from the fitted noise model (stationary Gaussian by FFT synthesis
   from its spectrum; ``calibration_km`` of them, at each speed
   bin in proportion to the record's windows there, vmapped), detected as the scan
   detects (greedily, templates taken out). A detection's
   ``false_alarm_probability`` is the share of those settlement-free kilometres
   whose highest peak is at least as high (at least 1 / calibration_km when none
   is).

What it leaves out, and says: each detection is fitted alone, on the record
with the detections found before it taken out, so a weaker neighbour within its
fit window is part of its noise (fit such pairs with ``profile="cosines:K"``);
the templates use the speed bin's centre (half a bin, 1 %, moves a centre by
~0.4 m before the fit);
the detection's own non-linearity in the amplitude (the subgrade loses contact)
is the fits' business, not the statistic's. The threshold is as good as the
Gaussian noise model: on full line simulations (benchmarks/bench_scan.py) it gave
2 false alarms in 40 km where 0.05 per km was asked.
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
from jax.sharding import PartitionSpec
from jaxtyping import Float

from .._pytree import check_range
from ..contact import SmoothContact
from ..dynamics import DEFAULT_DT, simulate
from ..fixed_point import RESULTS
from ..record import MAX_STEP_RATIO, Record
from ..scenario import Scenario
from ..settlement import CosineSettlement, FreeFormSettlement, SettlementSum, UniformSettlement
from ..track import Track
from ..vehicle import AbstractVehicle, Vehicle
from .noise import (
    NoiseModel,
    _autocovariance,
    irregularity_response_psd,
    ml_levels,
    transfer_function,
)

if TYPE_CHECKING:
    from .._types import KeyLike
    from ..contact import ContactLaw
    from ..modal import ModeCounts
    from .fitting import FitResult

__all__ = ["ScanResult", "scan", "TEMPLATE_AMPLITUDE", "LEAD", "TAIL", "SPEED_BIN",
           "DEFAULT_FALSE_ALARM_RATE", "DEFAULT_CALIBRATION_KM", "DEFAULT_WAVELENGTHS",
           "MIN_SENSOR_SHARE"]

TEMPLATE_AMPLITUDE = 0.008  # m, as the fit's multi-start (profiles.DEFAULT_GRID_AMPLITUDES)
LEAD = 37.5  # m from the window's first leading-wheelset position to the centre: the paper's
TAIL = 40.0  # m the rear wheelset runs past the section in a window: the car body's response
#             to a settlement (1-2 Hz bounce and pitch, damped) has died out by then
SPEED_BIN = 0.02  # relative width of a template speed bin: +-1 % of speed moves a centre by 0.4 m
# relative width of a noise bin (windows whose noise model is one mixture spectrum): the
# wheel-distance notches move with the speed and the matched filters lean on them; over a
# 2.4 % range a filter's variance ran 0.89-1.19 of the mixture's, over 0.9 % (this plus a
# window's own speed change at 0.25 m/s^2) within 4 % (tests/test_noise.py)
NOISE_SPEED_BIN = 0.005
DEFAULT_FALSE_ALARM_RATE = 0.05  # false detections per km of settlement-free line
DEFAULT_CALIBRATION_KM = 400  # km of settlement-free records drawn to set the threshold
# the template wavelengths: ~15 % apart, where a matched filter loses little (and the fit
# refines), over the settlement lengths that matter at speed
DEFAULT_WAVELENGTHS = (5.0, 6.0, 7.0, 8.0, 9.5, 11.0, 13.0, 15.0, 17.5, 20.0, 23.0, 27.0)
_CENTRE = 70.0  # m, the template run's settlement centre on the default track
# The model segment of templates and fits: the paper's track lengthened to 180 m, so that a
# window's run (LEAD + the longest wavelength + the vehicle + TAIL, ~120 m at a few per cent
# of speed drift) stays on it from the paper's start at 32.5 m
SCAN_SLABS = 36
_CHUNK = 1 << 15  # samples per FFT chunk
MAX_DETECTIONS_PER_KM = 50  # the greedy detection stops there at the latest
# How well a scaled template matches a settlement's response, relative: it misses the
# response's non-linearity in the amplitude (contact loss), the wavelength grid's spacing and
# the speed bin's width. Taken out, a detection leaves at most this share of its whitened
# size, so it lifts a peak within its reach by up to this share of its sqrt LR (_same).
TEMPLATE_ERROR = 0.25
# The same for a detection's fitted response. Measured on the README's record (seed 3): what
# the fit of its 8 mm / 8.3 m settlement left, 15.6 m past it where the rear bogie meets
# it, lifted a noise peak from LR 12.3 (the same record synthesised without that
# settlement) to 21.4, over the threshold (19.4): sqrt LR 3.51 -> 4.63, 0.062 of the
# detection's (sqrt 328 = 18.1). A converged fit's; 0.1 for margin; near a detection of
# LR 1000 a peak then needs ~57 to count (bench_scan's 5-12 mm settlements give 100-1300).
FIT_ERROR = 0.1
# A detection's fit window: from FIT_LEAD before its section until the rear wheelset is
# FIT_TAIL past it, rounded up to whole FIT_QUANTUM samples (a few layouts, each compiled
# once); half a scan window for the paper's settlement, so each fit costs half as much.
FIT_LEAD = 10.0  # m
FIT_TAIL = 30.0  # m
FIT_QUANTUM = 100  # samples
# The fits stop when Gauss-Newton predicts a chi^2 decrease under 1e-4 n (0.05 for a
# 500-sample window): far inside the parameters' own uncertainty
FIT_FTOL = 1e-4
# ... or after three rejected Levenberg-Marquardt steps running (damping x64 without a
# decrease: the objective is rough on the steps' scale; each trial is a Jacobian, and the
# GLS rounds in scan windows at the paper's resolution had spent 4-8 of them so)
FIT_MAX_REJECTIONS = 3
# A single cosine's GLS stage starts from the lowest of profiles.BASIN_SCALES x
# BASIN_OFFSETS around the least-squares optimum, so that stage only supplies the grid's
# centre and the first noise levels: it stops after this many LM steps (each a Jacobian,
# 3-4 s at the paper's resolution). So does the free form's, whose GLS stage starts where
# it stopped: run to convergence it had taken 16 steps of ~3 s (29 nodes, coarse preset)
# for changes in the fourth digit of the loss, which the GLS objective weighs differently
FIT_LS_STEPS = 4
# The free form's GLS stage runs one noise-level round, not fit's two: on the 300 m test
# record (9 mm / 14 m, coarse preset, 29 nodes) the second round moved the levels in the
# third digit (0.767 -> 0.764 of the PSD), the objective by 0.2 % and the deepest depth by
# 0.08 % (8.852 -> 8.845 mm), for 8 more Jacobians: 90 of the detection's 245 s
FIT_FREE_GLS_ROUNDS = 1
# The least share of a window's mean noise variance that the sensor's white noise must hold.
# The irregularity's response has a smooth covariance whose eigenvalues fall to round-off, so
# the whitening divides by the sensor variance along most of a window's directions: without
# measurable sensor noise (a record simulated without noise) the statistic would weigh the
# model's own small errors as settlements. ml_levels never returns less than 1e-9.
MIN_SENSOR_SHARE = 1e-6


@dataclasses.dataclass(frozen=True)
class DetectionFit:
    """A detection's fit: ``result`` on the record's samples ``first`` to ``first + n``, in
    model coordinates ``shift`` m behind the record's (whole slabs)."""

    result: FitResult
    first: int
    shift: float


@dataclasses.dataclass(frozen=True)
class ScanResult:
    """What a scan found. Positions are the record's (m), SI inside."""

    detections: list
    """One dict per detection (see ``rows``); besides the settlements.csv columns,
    ``leftover_statistic`` and ``leftover_centre_m``: the highest peak it left within a
    window's reach, off its place, once taken out (0 and None where none is)."""
    position: Float[np.ndarray, " n_windows"]
    """m, the centre each window's statistic is of."""
    statistic: Float[np.ndarray, " n_windows"]
    """Largest LR over the wavelengths."""
    wavelength: Float[np.ndarray, " n_windows"]
    """m, the wavelength that gave it."""
    threshold: float
    """The likelihood-ratio statistic a detection exceeds."""
    false_alarm_rate: float
    """Per km, asked for."""
    fits: list[DetectionFit | None]
    """Per detection (None where it was not fitted)."""
    noise_levels: dict
    """Irregularity scale and sensor std of both rounds."""
    gaps: list
    """(t0, t1) s where samples were missing (skipped)."""
    info: dict
    """Settings, kinematics, timings; ``merged_peaks``: the peaks above the threshold taken
    for what a detection left (``centre_m`` and ``wavelength_m`` on the template grid,
    ``statistic``, ``within`` its "place" or its "reach", ``detection_centre_m`` as fitted,
    ``share`` of the detection's statistic; a spot picked again after its template was
    taken out is listed again)."""

    def rows(self) -> list:
        return [dict(d) for d in self.detections]


def _pieces(record: Record, n: int):
    """Contiguous stretches of the record (gaps split it), and the gaps and skipped stretches."""
    steps = np.diff(record.time)
    typical = float(np.median(steps))
    cut = np.flatnonzero(steps > MAX_STEP_RATIO * typical)
    bounds = np.concatenate([[0], cut + 1, [record.n]])
    pieces, gaps, short = [], [], []
    for a, b in zip(bounds[:-1], bounds[1:]):
        (pieces if b - a >= n else short).append((int(a), int(b)))
    for c in cut:
        gaps.append((float(record.time[c]), float(record.time[c + 1])))
    return pieces, gaps, short, typical


def _check_record(record: Record):
    if record.position is None:
        raise ValueError(f"{record.source}: a scan needs the position_m column (the leading "
                         "wheelset's position along the line)")
    if not np.ptp(record.acc) > 0.0:
        raise ValueError(f"{record.source}: carbody_acc_m_s2 is constant "
                         f"({float(record.acc[0])!r} m/s^2 throughout): a dead sensor or a blank "
                         "column, nothing to scan")
    back = np.flatnonzero(np.diff(record.position) <= 0.0)
    if back.size:
        row = int(back[0]) + 1
        raise ValueError(f"{record.source}: position_m must increase with time (the train runs "
                         f"in +x); row {row + 2} ({record.position[row]!r} m) does not pass row "
                         f"{row + 1} ({record.position[row - 1]!r} m) ({back.size} such row(s))")


def _check_sensor_floor(record: Record, scale, sensor_var, lam):
    total = scale * float(np.mean(lam)) + sensor_var
    share = sensor_var / total if total > 0.0 else 0.0
    if not share >= MIN_SENSOR_SHARE:
        raise ValueError(
            f"{record.source}: the record holds no sensor noise the scan can measure (white "
            f"noise is {share:.2g} of its mean window variance; at least MIN_SENSOR_SHARE = "
            f"{MIN_SENSOR_SHARE:g} is needed to whiten by the noise model): a simulated record "
            "needs measurement noise (synth --noise)")


def _local_speed(t, x, span):
    """m/s, the position's slope over +-span/2 s (a moving least-squares line)."""
    v = np.gradient(x, t)
    k = max(1, int(round(span / float(np.median(np.diff(t))))))
    kernel = np.ones(k) / k
    padded = np.pad(v, (k // 2, k - 1 - k // 2), mode="edge")
    return np.convolve(padded, kernel, mode="valid")


# --- templates ---------------------------------------------------------------------------


def _template_case(p, track, vehicle, contact, sensor_offset, *, car, modes, dt, duration, n,
                   rate):
    """The sensor's acceleration at the record's sample times; p = (wavelength, speed,
    amplitude); NaN where the run refused its inputs."""
    settlement = CosineSettlement(p[2], p[0], _CENTRE)
    r = simulate(Scenario(track, vehicle, settlement, speed=p[1], contact=contact,
                          x0=_CENTRE - LEAD), modes=modes, dt=dt, duration=duration, throw=False)
    acc = jnp.interp(jnp.arange(n) / rate, r.t, r.carbody_acc_at(sensor_offset, car))
    return jnp.where(r.result == RESULTS.invalid_input, jnp.nan, acc)


@functools.partial(jax.jit, static_argnames=("mesh", "car", "modes", "dt", "duration", "n", "rate"))
def _template_batch(P, track, vehicle, contact, sensor_offset, *, mesh, **static):
    def local(P):
        return jax.vmap(lambda p: _template_case(p, track, vehicle, contact, sensor_offset,
                                                 **static))(P)

    spec = PartitionSpec("batch")
    return jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)(P)


def _templates(speeds, wavelengths, *, track, vehicle, contact, sensor_offset, sensor_car, modes,
               dt, n, rate, progress):
    """(B, G, n) the response to each template settlement: the run over it less the run over
    level track at the same speed (the fastener-passing ripple and the start, which the
    settlement-free model has too)."""
    from ..sweep import DEFAULT_MEMORY_BUDGET, _run_batched

    cases = np.array([(w, v, TEMPLATE_AMPLITUDE) for v in speeds for w in wavelengths]
                     + [(wavelengths[0], v, 0.0) for v in speeds])
    static = dict(car=sensor_car, modes=modes, dt=dt, duration=n / rate + dt, n=n, rate=rate)
    params = (track, vehicle, contact, jnp.asarray(sensor_offset))
    out, _ = _run_batched(params, static, cases, None, DEFAULT_MEMORY_BUDGET, progress,
                          batch=_template_batch, label="scan templates")
    if not np.all(np.isfinite(out)):
        raise ValueError("scan: a template run refused its inputs (speed, track or time step)")
    B, G = len(speeds), len(wavelengths)
    level = out[B * G:]
    return out[:B * G].reshape(B, G, n) - level[:, None, :]


# --- noise -------------------------------------------------------------------------------


def _spectra(ranges, *, track, vehicle, contact, modes, sensor_offset, sensor_car):
    """Each noise bin's irregularity-response ``(f, df, S)``: the mixture over the speeds
    its windows run at (``ranges``), one linearisation."""
    scenario = Scenario(track, vehicle, UniformSettlement(0.0), speed=float(ranges[0][0]),
                        contact=contact, x0=_CENTRE - LEAD)
    transfer = transfer_function(scenario, modes=modes, sensor_offset=sensor_offset,
                                 sensor_car=sensor_car)
    return [irregularity_response_psd(scenario, transfer=transfer, speed_range=r)
            for r in ranges]


@functools.lru_cache(maxsize=4)
def _model_parts(template_speeds, of_template, ranges, wavelengths, n, rate, track, vehicle,
                 contact, sensor_offset, sensor_car, modes, dt):
    """For each of B noise bins: its templates (B, G, n: those of template bin
    ``of_template[b]``, run at ``template_speeds``), its spectrum (over its speed range),
    its window covariance R in its eigenbasis (U (B, n, n), lam (B, n)); kept for the next
    scan with the same arguments."""
    M = _templates(template_speeds, np.asarray(wavelengths), track=track, vehicle=vehicle,
                   contact=contact, sensor_offset=sensor_offset, sensor_car=sensor_car,
                   modes=modes, dt=dt, n=n, rate=rate, progress=None)
    M = M[np.asarray(of_template)]
    spectra = _spectra(ranges, track=track, vehicle=vehicle, contact=contact, modes=modes,
                       sensor_offset=sensor_offset, sensor_car=sensor_car)
    R = np.stack([_toeplitz(_autocovariance(*sp, np.arange(n) / rate)) for sp in spectra])
    lam, U = np.linalg.eigh(R)
    for arr in (M, U, lam):
        arr.flags.writeable = False
    return M, spectra, U, np.clip(lam, 0.0, None)


def _toeplitz(column):
    k = np.arange(column.size)
    return column[np.abs(k[:, None] - k[None, :])]


# --- the statistic -----------------------------------------------------------------------


def _correlate(y, H):
    """(G, K) sum_i H[g, i] y[k + i] for every window start k (FFT). A circular
    convolution as long as ``y`` suffices: the windows that wrap are not returned."""
    n = H.shape[-1]
    K = y.shape[-1] - n + 1
    size = 1 << int(math.ceil(math.log2(y.shape[-1])))
    Y = jnp.fft.rfft(y, size)
    Hf = jnp.fft.rfft(H[..., ::-1], size)
    full = jnp.fft.irfft(Y[..., None, :] * Hf, size)
    return full[..., n - 1:n - 1 + K]


@jax.jit
def _statistic(y, H, E):
    """Largest one-sided LR over the templates, and which, at every window start of ``y``."""
    a = _correlate(y, H)
    lr = jnp.where(a > 0.0, a * a / E[:, None], 0.0)
    return jnp.max(lr, axis=-2), jnp.argmax(lr, axis=-2), a


def _at_place(apart, wavelength_a, wavelength_b):
    """Whether two peaks ``apart`` m apart are at one place: within half their wavelengths."""
    return apart < 0.5 * (wavelength_a + wavelength_b)


def _same(known, new, reach, threshold):
    """Whether peak ``new`` is what detection ``known`` left: at its place (within half their
    wavelengths), or within a window's ``reach`` and under the threshold once the most that
    ``known`` can have left there (its ``_error`` x its sqrt LR) is taken from it: the
    matched filter is linear in the record (sqrt LR, its positive part, subadditive), so what
    a detection leaves adds to the noise's peak in sqrt LR, by at most its whitened size."""
    apart = abs(known["centre_m"] - new["centre_m"])
    return _at_place(apart, known["wavelength_m"], new["wavelength_m"]) or (
        apart < reach and math.sqrt(new["statistic"])
        <= known["_error"] * math.sqrt(known["statistic"]) + math.sqrt(threshold))


def _greedy_heights(y, st, which, amp, M, floor, *, spacing, reach, wavelengths, local, error):
    """Statistics of the detections the scan's greedy procedure (its scaled templates taken
    out, each detection's leftover taken as ``error``: the scan's) makes on the calibration
    record ``y`` down to ``floor`` (which stands for the threshold); ``local(res, s0, s1)``
    evaluates windows s0..s1-1 of a residual. Positions: ``spacing`` m per sample."""
    n = M.shape[-1]
    res, st, which, amp = y.copy(), st.copy(), which.copy(), amp.copy()
    found = []
    for _ in range(100):
        k = int(np.argmax(st))
        if st[k] < floor:
            break
        row = {"centre_m": k * spacing, "wavelength_m": float(wavelengths[which[k]]),
               "statistic": float(st[k]), "_error": error}
        if not any(_same(d, row, reach, floor) for d in found):
            found.append(row)
        res[k:k + n] -= amp[k] * M[which[k]]
        s0, s1 = max(0, k - n + 1), min(st.size, k + n)
        st[s0:s1], which[s0:s1], amp[s0:s1] = local(res, s0, s1)
    return [d["statistic"] for d in found]


def _gaussian_records(key, eigenvalues, n_records, length):
    """``n_records`` stationary Gaussian series of ``length`` samples whose covariance is the
    circulant one with ``eigenvalues`` (its FFT; nonnegative): two records per complex
    draw, its real and imaginary parts."""
    m = eigenvalues.size
    half = -(-n_records // 2)
    z = jax.random.normal(key, (half, 2, m))
    spec = jnp.sqrt(jnp.asarray(eigenvalues) / m) * (z[:, 0] + 1j * z[:, 1])
    out = jnp.fft.fft(spec, axis=-1)[:, :length]
    return jnp.concatenate([out.real, out.imag])[:n_records]


def _circulant_eigenvalues(f, df, S, rate, size):
    """The eigenvalues of a ``size``-sample circulant covariance whose spectrum is the
    one-sided PSD ``S`` at ``f`` (Hz, spacing ``df``): its lags are the autocovariance
    folded with period size / rate (nonnegative by construction, unlike a circulant embedding
    of the band-limited autocovariance itself, whose slow sinc tails make it indefinite)."""
    fj = np.abs(np.fft.fftfreq(size, 1.0 / rate))
    inside = (fj >= f[0] - 0.5 * df) & (fj <= f[-1] + 0.5 * df)
    return np.where(inside, 0.5 * rate * np.interp(fj, f, S), 0.0)


# --- the scan ----------------------------------------------------------------------------


def scan(record: Record, *, vehicle: AbstractVehicle | None = None, track: Track | None = None,
         modes: ModeCounts | None = None, dt: float = DEFAULT_DT,
         contact: ContactLaw | None = None, sensor_offset: float = 0.0, sensor_car: int = 0,
         wavelengths: Sequence[float] = DEFAULT_WAVELENGTHS,
         false_alarm_rate: float = DEFAULT_FALSE_ALARM_RATE,
         calibration_km: int = DEFAULT_CALIBRATION_KM, profile: str = "cosine",
         key: KeyLike | None = None, fit_detections: bool = True,
         progress: Callable[[str], object] | None = print) -> ScanResult:
    """Scan ``record`` for settlements (see the module docstring).

    ``track`` is the model's segment (default ``Track(n_slabs=SCAN_SLABS)``, slabs
    laid from its ``x_start``: ``.with_joint_at(x)`` for a surveyed joint at ``x``);
    ``modes``/``dt`` its resolution; ``contact`` the subgrade law of the
    templates and fits (default the fit's ``SmoothContact()``); ``sensor_offset``
    (m, forward +) where the accelerometer sits, on car ``sensor_car`` (a train's leading car
    is 0). ``wavelengths`` (m): the
    template grid. ``false_alarm_rate``: false detections per km of
    settlement-free line the threshold allows; ``calibration_km`` km of
    settlement-free records set it (``key``, a PRNG key, draws them). ``profile``:
    ``"cosine"``, ``"cosines:K"`` or ``"free"`` (nodal depths over twice the
    template's wavelength; the columns are its deepest depth, depth-weighted centre
    and twice its width at half depth) for the fits; ``fit_detections=False`` stops
    after detection.

    Args:
        record: a ``Record`` with ``position_m`` (uniformly sampled, any length).
        vehicle: the model's vehicle (default ``Vehicle()``, CRH3).
        track: the model's segment (above).
        modes: its modal resolution.
        dt: s, the model's time step.
        contact: the subgrade law of templates and fits.
        sensor_offset: m, forward + of the car-body centre.
        sensor_car: the car carrying the sensor.
        wavelengths: m, the template grid.
        false_alarm_rate: false detections per km of settlement-free line allowed.
        calibration_km: km of settlement-free records drawn for the threshold.
        profile: ``"cosine"``, ``"cosines:K"`` or ``"free"``.
        key: a JAX PRNG key for the calibration draws (default ``PRNGKey(0)``).
        fit_detections: fit each detection (False: detection only).
        progress: called with progress lines (None: silent).

    Returns:
        A ``ScanResult``: the detections (one dict each, SI and the CSV's columns),
        the statistic along the line, the threshold, the fits, noise levels, gaps
        and settings.
    """
    t_all = time.perf_counter()
    say = progress if progress is not None else (lambda *a, **k: None)
    vehicle = Vehicle() if vehicle is None else vehicle
    track = Track(n_slabs=SCAN_SLABS) if track is None else track
    modes = track.default_modes() if modes is None else modes
    contact = SmoothContact() if contact is None else contact
    key = jax.random.PRNGKey(0) if key is None else key
    check_range("false_alarm_rate", false_alarm_rate, 0.0, lo_open=True, unit="per km")
    if not (isinstance(calibration_km, (int, np.integer)) and calibration_km >= 1):
        raise ValueError(f"calibration_km must be a whole number >= 1; got {calibration_km!r}")
    if math.floor(false_alarm_rate * calibration_km) < 1:
        raise ValueError(f"false_alarm_rate: {false_alarm_rate:g} per km needs more than "
                         f"{calibration_km} km of calibration records (calibration_km >= "
                         f"{math.ceil(1.0 / false_alarm_rate)})")
    wavelengths = np.asarray(wavelengths, float)
    check_range("wavelengths", wavelengths, 0.0, lo_open=True, unit="m")
    count = _profile_count(profile)
    _check_record(record)
    vehicle.check_sensor(sensor_offset, sensor_car)
    rear = vehicle.wheelset_span

    # kinematics and windows
    t, x, y = record.time, record.position, record.acc
    v = _local_speed(t, x, span=0.5)
    v_lo, v_hi = float(v.min()), float(v.max())
    if v_lo <= 0.0:
        raise ValueError(f"{record.source}: the speed from position_m must stay positive; its "
                         f"smoothed value falls to {v_lo:.3g} m/s")
    reach = LEAD + 0.5 * float(wavelengths.max()) + rear + TAIL
    rate = 1.0 / float(np.median(np.diff(t)))
    n = int(math.ceil(reach / v_lo * rate))
    pieces, gaps, short, _ = _pieces(record, n)
    for g0, g1 in gaps:
        say(f"scan: samples missing between t = {g0:.6g} s and {g1:.6g} s: skipped")
    for a, b in short:
        say(f"scan: {b - a} samples from t = {t[a]:.6g} s are fewer than a window ({n}): "
            "skipped")
    if not pieces:
        raise ValueError(f"{record.source}: the record is shorter than one window: a scan "
                         f"window holds {n} samples ({n / rate:.3g} s, {reach:.4g} m at "
                         f"{v_lo:.4g} m/s), the longest stretch without gaps "
                         f"{max(b - a for a, b in short)} samples")
    lo, hi = np.log(v_lo), np.log(v_hi)
    def bins_of(width):
        count = max(1, int(math.ceil((hi - lo) / math.log1p(width) - 1e-9)))
        return count, np.exp(lo + (hi - lo) * (np.arange(count) + 0.5) / count)

    # noise bins (speeds: their centres) are finer than template bins: each noise bin
    # takes the templates of the template bin its centre falls in
    n_templates, template_speeds = bins_of(SPEED_BIN)
    n_bins, speeds = bins_of(NOISE_SPEED_BIN)
    of_template = tuple(int(i) for i in np.minimum(
        (np.arange(n_bins) + 0.5) * n_templates // n_bins, n_templates - 1))
    # a window is binned by its middle's speed; its ends run up to half its change away
    pad = 0.5 * max(float(np.max(np.abs(np.log(v[a + n - 1:b]) - np.log(v[a:b - n + 1]))))
                    for a, b in pieces)
    edges = np.exp(lo + (hi - lo) * np.arange(n_bins + 1) / n_bins)
    ranges = tuple((float(edges[i] * math.exp(-pad)), float(edges[i + 1] * math.exp(pad)))
                   for i in range(n_bins))
    # a window lasts n samples at every speed: the fastest bin's run must stay on the track
    end = _CENTRE - LEAD + float(template_speeds.max()) * (n / rate + 2 * dt)
    if end > track.x_end:
        raise ValueError(
            f"{record.source}: its speed varies from {v_lo:.4g} to {v_hi:.4g} m/s; a scan "
            f"window sized for the slowest ({n / rate:.3g} s) takes the fastest to x = "
            f"{end:.4g} m, past the model track's end ({track.x_end:g} m): scan the record in "
            "parts whose speeds differ less, or give a longer track (Track.n_slabs)")

    # templates and noise spectra: the same for every record with these speeds and layout
    t0 = time.perf_counter()
    model = (tuple(float(s) for s in template_speeds), of_template, ranges,
             tuple(float(w) for w in wavelengths), n, rate,
             track, vehicle, contact, float(sensor_offset), int(sensor_car), modes, float(dt))
    say(f"scan: templates at {n_templates} speed(s) x {len(wavelengths)} wavelengths, noise "
        f"spectra at {n_bins}")
    try:
        M, spectra, U, lam = _model_parts(*model)
    except TypeError:  # a traced or array-valued parameter: not hashable, not kept
        M, spectra, U, lam = _model_parts.__wrapped__(*model)
    t_model = time.perf_counter() - t0
    say(f"scan: model parts in {t_model:.1f} s")

    def window_bins(a, b):
        mid = np.arange(a, b - n + 1) + n // 2
        return np.clip(np.searchsorted(np.log(speeds) + 0.5 * (hi - lo) / n_bins,
                                       np.log(v[mid])), 0, n_bins - 1)

    def levels(excluded):
        """ML levels over non-overlapping windows whose span meets none of ``excluded``
        (the stretches where a detection's response is), pooled per speed bin and
        eigenvector: memory B x n, whatever the record's length."""
        c2, counts = np.zeros_like(lam), np.zeros_like(lam)
        for a, b in pieces:
            for k in range(a, b - n + 1, n):
                if any(x[k] <= e1 and x[k + n - 1] >= e0 for e0, e1 in excluded):
                    continue
                bk = window_bins(k, k + n)[0]
                c2[bk] += (U[bk].T @ y[k:k + n]) ** 2
                counts[bk] += 1.0
        if not counts.any():
            raise ValueError(f"{record.source}: no settlement-free window left to estimate "
                             "the noise levels from")
        used = counts[:, 0] > 0
        return ml_levels(c2[used], lam[used], counts=counts[used])

    def filters(scale, sensor_var):
        var = scale * lam + sensor_var  # (B, n)
        Sinv_M = np.einsum("bij,bgj->bgi", U, np.einsum("bkj,bgk->bgj", U, M) / var[:, None, :])
        return Sinv_M, np.einsum("bgi,bgi->bg", Sinv_M, M)

    def evaluate(res, bins, H, E, s, e):
        """(stat, template, amplitude scale) of windows s..e-1 of a piece's residual ``res``."""
        stat, which, amp = np.zeros(e - s), np.zeros(e - s, int), np.zeros(e - s)
        per = max(1, _CHUNK - n + 1)  # windows per chunk: the chunk's samples are _CHUNK
        for c0 in range(s, e, per):
            c1 = min(e, c0 + per)
            # zero-padded to a power of two: a few compiled sizes, not one per stretch
            seg = res[c0:c1 + n - 1]
            seg = jnp.asarray(np.pad(seg, (0, (1 << int(math.ceil(math.log2(seg.size))))
                                           - seg.size)))
            for bk in np.unique(bins[c0:c1]):
                st, g, corr = (np.asarray(q)[..., :c1 - c0] for q in _statistic(
                    seg, jnp.asarray(H[bk]), jnp.asarray(E[bk])))
                sel = bins[c0:c1] == bk
                out = slice(c0 - s, c1 - s)
                stat[out][sel] = st[sel]
                which[out][sel] = g[sel]
                amp[out][sel] = (corr[g, np.arange(g.size)] / E[bk][g])[sel]
        return stat, which, amp

    def detect(scale, sensor_var, threshold, refine=None):
        """The statistic along the line, and detections found greedily: the highest window
        above ``threshold``, its response taken out of the record, the windows it overlaps
        evaluated again, until none is above. Taking each one out removes its side lobes
        (a template moved by the bogie distance still correlates with it). The response
        taken out is the scaled template's, or with ``refine(row, piece, index)`` (it
        fits the detection) the fitted settlement's over the whole window."""
        H, E = filters(scale, sensor_var)
        first, found, merged = [], [], []
        state = []
        for a, b in pieces:
            bins = window_bins(a, b)
            res = y[a:b].copy()
            st, which, amp = evaluate(res, bins, H, E, 0, b - a - n + 1)
            first.append((x[a:b - n + 1] + LEAD, st.copy(), wavelengths[which]))
            state.append([res, bins, st, which, amp])
        cap = MAX_DETECTIONS_PER_KM * max(1, int(math.ceil(length_km)))
        for _ in range(10 * cap):  # picks, merged re-picks included
            best = [(float(np.max(q[2])) if q[2].size else 0.0) for q in state]
            p = int(np.argmax(best))
            if best[p] <= threshold:
                break
            if len(found) >= cap:
                say(f"scan: stopped at {cap} detections ({MAX_DETECTIONS_PER_KM} per km); "
                    "the record is not a settled line's, or the threshold is far too low")
                break
            res, bins, st, which, amp = state[p]
            k = int(np.argmax(st))
            a = pieces[p][0]
            g, c = int(which[k]), float(amp[k])
            row = {"centre_m": float(x[a + k] + LEAD), "amplitude_mm": 1e3 * TEMPLATE_AMPLITUDE * c,
                   "wavelength_m": float(wavelengths[g]), "statistic": float(st[k]),
                   "_error": TEMPLATE_ERROR}
            response = c * M[bins[k], g]
            # what a detection leaves in the record, its model being only so exact, is that
            # detection, not another
            of = next((d for d in found if _same(d, row, reach, threshold)), None)
            if of is not None:
                at = _at_place(abs(of["centre_m"] - row["centre_m"]), of["wavelength_m"],
                               row["wavelength_m"])
                merged.append((row, of, "place" if at else "reach"))
            else:
                found.append(row)
                if refine is not None:
                    residual = record.acc.copy()
                    residual[a:pieces[p][1]] = res
                    fitted = refine(row, pieces[p], a + k,
                                    dataclasses.replace(record, acc=residual))
                    row["fit"] = fitted
                    if fitted is not None:
                        response = fitted[1]
                        # FIT_ERROR was measured on a converged fit
                        if fitted[0].result.converged:
                            row["_error"] = FIT_ERROR
            res[k:k + n] -= response
            s0, s1 = max(0, k - n + 1), min(st.size, k + n)
            st[s0:s1], which[s0:s1], amp[s0:s1] = evaluate(res, bins, H, E, s0, s1)
            if of is None:
                # the highest peak it left within reach, off its place (reported: how
                # close to the side-lobe rule's bound its leftovers come)
                apart = np.abs(x[a + s0:a + s1] + LEAD - row["centre_m"])
                near = (apart < reach) & ~_at_place(apart, row["wavelength_m"],
                                                    wavelengths[which[s0:s1]])
                j = int(np.argmax(np.where(near, st[s0:s1], -1.0)))
                row["leftover_statistic"] = float(st[s0 + j]) if near[j] else 0.0
                row["leftover_centre_m"] = float(x[a + s0 + j] + LEAD) if near[j] else None
        pos = np.concatenate([q[0] for q in first])
        return (found, pos, np.concatenate([q[1] for q in first]),
                np.concatenate([q[2] for q in first]), H, E, merged)

    def refine(row, piece, index, data):
        """Fit a detection on ``data`` (the record with the detections before it taken out):
        ``(DetectionFit, its response over the scan window at index)``, or None when the
        fit cannot take it (kept, and said)."""
        t_fit = time.perf_counter()
        speed = np.log(np.interp(row["centre_m"], x, v))
        bin_ = int(np.clip(np.searchsorted(np.log(speeds) + 0.5 * (hi - lo) / n_bins, speed),
                           0, n_bins - 1))
        try:
            result = _fit_detection(data, row, spectra[bin_], piece, count=count,
                                    track=track, vehicle=vehicle, modes=modes, dt=dt,
                                    contact=contact, sensor_offset=sensor_offset,
                                    sensor_car=sensor_car, rear=rear)
            response = _response(data, index, n, result, track=track, vehicle=vehicle,
                                 modes=modes, dt=dt, contact=contact,
                                 sensor_offset=sensor_offset, sensor_car=sensor_car)
        except ValueError as err:
            say(f"scan: the fit of the detection at {row['centre_m']:.1f} m failed: {err}")
            return None
        timing.append(time.perf_counter() - t_fit)
        say(f"scan fits: {len(timing)} done, {np.mean(timing):.1f} s each")
        return result, response

    def calibrate(scale, sensor_var, key, error):
        """Detection statistics per settlement-free km, from Gaussian records drawn from
        the noise model at each speed bin (kilometres in proportion to the record's windows
        in the bin), detected as the scan detects (greedy, templates taken out, ``_same``):
        every detection down to the raw per-km maxima's would-be threshold, and at least
        each km's highest peak. The side-lobe rule (``_same``) takes that would-be
        threshold for the threshold, which is at least as high: the calibration merges a
        little less than the scan, so the threshold errs high (fewer false alarms). Every
        detection's leftover is taken as ``error``: the scan's for a converged fit."""
        H, E = filters(scale, sensor_var)
        share = np.bincount(np.concatenate([window_bins(a, b) for a, b in pieces]),
                            minlength=n_bins).astype(float)
        per_bin = np.floor(calibration_km * share / share.sum()).astype(int)
        rest = calibration_km - per_bin.sum()
        per_bin[np.argsort(-(calibration_km * share / share.sum() - per_bin))[:rest]] += 1
        draws = []  # (bin, records)
        for bk in np.flatnonzero(per_bin):
            f, df, S = spectra[bk]
            length = int(math.ceil(1000.0 / speeds[bk] * rate)) + n - 1
            size = 1 << int(math.ceil(math.log2(2 * length)))
            eig = scale * _circulant_eigenvalues(f, df, S, rate, size) + sensor_var
            Hb, Eb = jnp.asarray(H[bk]), jnp.asarray(E[bk])
            for start in range(0, int(per_bin[bk]), 20):
                key, sub = jax.random.split(key)
                ys = _gaussian_records(sub, eig, min(20, int(per_bin[bk]) - start), length)
                stats = jax.vmap(lambda yy, Hb=Hb, Eb=Eb: _statistic(yy, Hb, Eb)[0])(ys)
                draws.extend((bk, np.asarray(yy), float(jnp.max(st_)))
                             for yy, st_ in zip(ys, stats))
        tops = [[m] for _, _, m in draws]
        floor = _threshold(tops, false_alarm_rate)
        heights = []
        for bk, yy, top in draws:
            if top < floor:
                heights.append([top])
                continue
            st_, which_, amp_ = evaluate(yy, np.full(yy.size, bk), H, E, 0, yy.size - n + 1)
            heights.append(_greedy_heights(yy, st_, which_, amp_, M[bk], floor,
                                           spacing=speeds[bk] / rate, reach=reach,
                                           wavelengths=wavelengths,
                                           local=lambda r, s0, s1, bk=bk: evaluate(
                                               r, np.full(r.size, bk), H, E, s0, s1),
                                           error=error))
        return heights

    # round 1: levels from every window; detect; round 2: levels clear of the detections
    t0 = time.perf_counter()
    length_km = float(sum(x[b - 1] - x[a] for a, b in pieces)) / 1000.0
    key_cal1, key_cal2 = jax.random.split(key)
    scale, sensor_var = levels(())
    _check_sensor_floor(record, scale, sensor_var, lam)
    noise_levels = {"round_1": {"irregularity_scale": scale,
                                "sensor_std_m_s2": math.sqrt(sensor_var)}}
    km = calibrate(scale, sensor_var, key_cal1, TEMPLATE_ERROR)
    threshold = _threshold(km, false_alarm_rate)
    found, pos, stat, wave, H, E, merged = detect(scale, sensor_var, threshold)
    timing = []
    if found:
        # where a detection's response is: its section, the vehicle over it, the ringing
        excluded = [(d["centre_m"] - 0.5 * d["wavelength_m"],
                     d["centre_m"] + 0.5 * d["wavelength_m"] + rear + TAIL) for d in found]
        try:
            scale, sensor_var = levels(excluded)
        except ValueError as err:
            say(f"scan: {err}; the first round's levels are kept")
        _check_sensor_floor(record, scale, sensor_var, lam)
        km = calibrate(scale, sensor_var, key_cal2,
                       FIT_ERROR if fit_detections else TEMPLATE_ERROR)
        threshold = _threshold(km, false_alarm_rate)
        found, pos, stat, wave, H, E, merged = detect(scale, sensor_var, threshold,
                                                      refine if fit_detections else None)
    found.sort(key=lambda d: d["centre_m"])
    noise_levels["final"] = {"irregularity_scale": scale, "sensor_std_m_s2": math.sqrt(sensor_var)}
    say(f"scan: {len(found)} detection(s) above LR {threshold:.4g} (false-alarm rate "
        f"{false_alarm_rate:g} per km from {calibration_km} km of settlement-free records)")
    fits = []
    for row in found:
        row["false_alarm_probability"] = _exceedance(km, row["statistic"])
        fitted = row.pop("fit", None)
        row.pop("_error")
        fits.append(None if fitted is None else fitted[0])
        if fitted is not None:
            row.update(_fitted_columns(fitted[0].result, fitted[0].shift))
    # after the fits moved the detections' centres
    merged = [{"centre_m": row["centre_m"], "wavelength_m": row["wavelength_m"],
               "statistic": row["statistic"], "within": where,
               "detection_centre_m": of["centre_m"], "share": row["statistic"] / of["statistic"]}
              for row, of, where in merged]
    t_fits = float(np.sum(timing))
    t_detect = time.perf_counter() - t0 - t_fits
    info = {"rate_hz": rate, "window_samples": n, "window_s": n / rate, "lead_m": LEAD,
            "tail_m": TAIL, "wavelengths_m": [float(w) for w in wavelengths],
            "template_speeds_m_s": [float(s) for s in template_speeds],
            "speed_range_m_s": [v_lo, v_hi], "noise_bin_ranges_m_s": [list(r) for r in ranges],
            "template_amplitude_m": TEMPLATE_AMPLITUDE, "calibration_km": int(calibration_km),
            "length_km": length_km, "sensor_offset_m": float(sensor_offset),
            "sensor_car": int(sensor_car),
            "modes": [modes.rail, modes.slab, modes.base], "dt_s": dt,
            "skipped": [[float(t[a]), float(t[b - 1])] for a, b in short],
            "merged_peaks": merged,
            "seconds": {"templates_and_noise_spectra": t_model,
                        "detection_and_calibration": t_detect, "fits": t_fits,
                        "total": time.perf_counter() - t_all}}
    return ScanResult(found, pos, stat, wave, threshold, float(false_alarm_rate), fits,
                      noise_levels, gaps, info)


def _profile_count(profile):
    """Cosines per detection's fit; 0 for the free form."""
    if profile == "cosine":
        return 1
    if profile == "free":
        return 0
    if isinstance(profile, str) and profile.startswith("cosines:"):
        try:
            k = int(profile.split(":", 1)[1])
        except ValueError:
            k = 0
        if k >= 1:
            return k
    raise ValueError(f"profile must be 'cosine', 'cosines:K' (K >= 1 whole) or 'free'; got "
                     f"{profile!r}")


def _threshold(heights_per_km, rate):
    """The peak height exceeded ``rate`` times per km of the calibration records: the
    (k+1)-th highest of their peaks, k = rate x their kilometres."""
    heights = np.sort(np.concatenate([np.asarray(h, float) for h in heights_per_km]))[::-1]
    k = int(math.floor(rate * len(heights_per_km)))
    if k < 1:
        raise ValueError(f"false_alarm_rate: {rate:g} per km needs more than "
                         f"{len(heights_per_km)} km of calibration records (calibration_km "
                         f">= {math.ceil(1.0 / rate)})")
    if k >= heights.size:
        raise ValueError(f"the calibration records hold {heights.size} peaks, too few for "
                         f"{rate:g} false alarms per km over {len(heights_per_km)} km")
    return float(heights[k])


def _exceedance(heights_per_km, value):
    """Share of settlement-free kilometres with a peak >= ``value`` (at least 1 / their count)."""
    hits = sum(1 for h in heights_per_km if h and max(h) >= value)
    return max(hits, 1) / len(heights_per_km)


def _fit_detection(record, row, spectrum, piece, *, count, track, vehicle, modes, dt, contact,
                   sensor_offset, sensor_car, rear):
    """Fit one detection on the record's window around it, in the model track's coordinates:
    moved by whole slabs and cut to a whole number of ``FIT_QUANTUM`` samples, so that
    windows share a few layouts, each compiled once."""
    from .fitting import fit
    from .profiles import CosineProfile, FreeProfile

    centre, wave = row["centre_m"], row["wavelength_m"]
    x = record.position
    first = int(np.searchsorted(x, centre - 0.5 * wave - FIT_LEAD))
    last = int(np.searchsorted(x, centre + 0.5 * wave + rear + FIT_TAIL))
    n = FIT_QUANTUM * int(math.ceil((last - first) / FIT_QUANTUM))
    if first < piece[0] or first + n > piece[1]:
        raise ValueError(f"its window (samples {first} to {first + n}) runs past the record's "
                         "end or a gap")
    period = float(track.slab_period)
    shift = period * round((centre - _CENTRE) / period)
    exp = _window_experiment(record, first, n, shift, track=track, vehicle=vehicle,
                             modes=modes, dt=dt, contact=contact, sensor_offset=sensor_offset,
                             sensor_car=sensor_car)
    window = exp.record
    # the scan's spectrum at this speed: the fit re-estimates its levels on the window
    noise = NoiseModel.from_spectrum(window.elapsed, *spectrum,
                                     info={"psd": "Chinese high-speed ballastless, vertical "
                                                  "(paper Eq. 20)", "from": "scan"})
    if count == 0:
        # nodes over twice the template's wavelength: room for a settlement up to ~twice as
        # long, started from the template's cosine
        lo, hi = exp.coverage
        prof = FreeProfile((max(lo, centre - shift - wave), min(hi, centre - shift + wave)))
        start = np.asarray(CosineSettlement(
            min(max(row["amplitude_mm"] * 1e-3, 1e-4), 0.05), wave, centre - shift)(
            jnp.asarray(prof.nodes)))
        result = fit(exp, prof, start=start, noise=noise, ftol=FIT_FTOL,
                     max_rejections=FIT_MAX_REJECTIONS, max_iter=FIT_LS_STEPS,
                     gls_rounds=FIT_FREE_GLS_ROUNDS, progress=None)
        return DetectionFit(result, first, shift)
    prof = CosineProfile(exp.coverage, count=count)
    start = None
    if count == 1:
        lo, hi = exp.coverage
        wl = min(max(wave, prof.wavelength_bounds[0] + 0.1), prof.wavelength_bounds[1] - 0.1)
        c = min(max(centre - shift, lo + 0.5 * wl + 0.05), hi - 0.5 * wl - 0.05)
        start = np.array([min(max(row["amplitude_mm"] * 1e-3, 1e-4), 0.05), wl, c])
    single = {"gls_starts": prof.basin_starts, "max_iter": FIT_LS_STEPS} if count == 1 else {}
    result = fit(exp, prof, start=start, noise=noise, ftol=FIT_FTOL,
                 max_rejections=FIT_MAX_REJECTIONS, progress=None, **single)
    return DetectionFit(result, first, shift)


def _response(record, index, n, fitted, *, track, vehicle, modes, dt, contact, sensor_offset,
              sensor_car):
    """(n,) the fitted settlement's response at the sensor over the scan window of ``n``
    samples from ``index``: the record's own kinematics, the fit's coordinates."""
    exp = _window_experiment(record, index, n, fitted.shift, track=track, vehicle=vehicle,
                             modes=modes, dt=dt, contact=contact, sensor_offset=sensor_offset,
                             sensor_car=sensor_car)
    settlement = fitted.result.settlement
    # less the run over level track, as the templates: one structure, one program
    return np.asarray(exp.predict(settlement)) - np.asarray(exp.predict(_level(settlement)))


def _window_experiment(record, first, n, shift, **model):
    """The ``Experiment`` of the record's samples ``first`` to ``first + n``, positions moved
    ``shift`` m (whole slabs) onto the model track."""
    from .experiment import Experiment

    k = first + np.arange(n)
    window = Record(time=record.time[k], acc=record.acc[k], position=record.position[k] - shift,
                    source=f"{record.source} from sample {first}")
    return Experiment.from_record(window, **model)


def _level(settlement):
    """The same profile at zero amplitude (cosines, sums of them, or the free form)."""
    if isinstance(settlement, SettlementSum):
        return SettlementSum(tuple(_level(p) for p in settlement.parts))
    if isinstance(settlement, FreeFormSettlement):
        return dataclasses.replace(settlement, values=0.0 * settlement.values)
    return dataclasses.replace(settlement, amplitude=0.0 * settlement.amplitude)


def _free_summary(nodes, depths):
    """(deepest depth, centre, equivalent wavelength) of nodal depths (m): the centre is the
    depth-weighted mean position of the settled nodes, the wavelength twice the width at
    half the deepest depth (a cosine's own wavelength), the profile piecewise linear and
    zero one node beyond the first and last."""
    h = nodes[1] - nodes[0]
    x = np.concatenate([[nodes[0] - h], nodes, [nodes[-1] + h]])
    z = np.concatenate([[0.0], depths, [0.0]])
    k = int(np.argmax(z))
    top = z[k]
    if top <= 0.0:  # no settlement at all (heave everywhere): no width to speak of
        return float(top), float(x[k]), 0.0
    pos = np.clip(z, 0.0, None)
    centre = float(np.sum(x * pos) / np.sum(pos))
    half = 0.5 * top

    def crossing(step):
        j = k
        while 0 < j < z.size - 1 and z[j + step] > half:
            j += step
        a, b = z[j], z[j + step]
        return x[j] + step * h * (a - half) / (a - b)

    return float(top), centre, float(2.0 * (crossing(1) - crossing(-1)))


def _free_columns(result, shift):
    """The free form's summary columns and their linearised standard deviations
    (the fit's covariance of the nodal depths through the summary's finite-difference
    Jacobian)."""
    p, C = np.asarray(result.params), np.asarray(result.cov)
    nodes = np.asarray(result.profile.nodes)
    base = np.array(_free_summary(nodes, p))
    eps = 1e-6 * max(float(np.max(np.abs(p))), 1e-4)
    J = np.empty((3, p.size))
    for i in range(p.size):
        d = np.zeros(p.size)
        d[i] = eps
        J[:, i] = (np.array(_free_summary(nodes, p + d))
                   - np.array(_free_summary(nodes, p - d))) / (2 * eps)
    sd = np.sqrt(np.clip(np.einsum("ki,ij,kj->k", J, C, J), 0.0, None))
    return {"amplitude_mm": 1e3 * base[0], "amplitude_mm_std": 1e3 * sd[0],
            "wavelength_m": base[2], "wavelength_m_std": sd[2],
            "centre_m": base[1] + shift, "centre_m_std": sd[1]}


def _fitted_columns(result, shift):
    p, sd = np.asarray(result.params), np.asarray(result.std)
    out = {}
    if isinstance(result.settlement, FreeFormSettlement):
        out.update(_free_columns(result, shift))
    elif p.size == 3:
        out.update(amplitude_mm=1e3 * p[0], amplitude_mm_std=1e3 * sd[0], wavelength_m=p[1],
                   wavelength_m_std=sd[1], centre_m=p[2] + shift, centre_m_std=sd[2])
    else:  # several cosines in one detection: the largest one's columns, the rest in fits
        big = int(np.argmax(p[0::3]))
        out.update(amplitude_mm=1e3 * p[3 * big], amplitude_mm_std=1e3 * sd[3 * big],
                   wavelength_m=p[3 * big + 1], wavelength_m_std=sd[3 * big + 1],
                   centre_m=p[3 * big + 2] + shift, centre_m_std=sd[3 * big + 2])
    out["fit_converged"] = bool(result.converged)
    return {k: (float(v) if not isinstance(v, bool) else v) for k, v in out.items()}
