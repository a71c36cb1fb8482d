"""The scan of one record, in stages: the frozen model for its speeds, the noise levels, the
threshold, detection, refinement (each detection fitted), and the result."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import jax
import numpy as np
from jaxtyping import Float

from ..._pytree import check_range
from ...acquisition import Filter
from ...contact import SmoothContact
from ...dynamics import DEFAULT_DT
from ...record import Record
from ...track import Track
from ...vehicle import AbstractVehicle, Vehicle
from ..bias import DEFAULT_BIAS, bias_count
from .calibration import (
    DEFAULT_CALIBRATION_KM,
    DEFAULT_FALSE_ALARM_RATE,
    calibrate,
    exceedance,
    threshold,
)
from .detection import TEMPLATE_ERROR, detect, line_bias, noise_levels
from .model import (
    DEFAULT_WAVELENGTHS,
    LEAD,
    SCAN_SLABS,
    TAIL,
    TEMPLATE_AMPLITUDE,
    Line,
    ScanModel,
    local_speed,
)
from .refinement import FIT_ERROR, DetectionFit, fitted_columns, profile_count, refiner

if TYPE_CHECKING:
    from ..._types import KeyLike
    from ...contact import ContactLaw
    from ...modal import ModeCounts

__all__ = ["ScanResult", "scan", "MIN_SENSOR_SHARE"]

# The least share of a window's mean noise variance that the sensor's white noise must hold.
# The irregularity's response has a smooth covariance whose eigenvalues fall to round-off, so
# the whitening divides by the sensor variance along most of a window's directions: without
# measurable sensor noise (a record simulated without noise) the statistic would weigh the
# model's own small errors as settlements. ml_levels never returns less than 1e-9.
MIN_SENSOR_SHARE = 1e-6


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
    model: ScanModel | None = dataclasses.field(default=None, compare=False, repr=False)
    """The scan's frozen model (templates, noise spectra, resolution): what a later fit of
    the record's windows runs on (``scan_passes``)."""

    def rows(self) -> list:
        return [dict(d) for d in self.detections]


def scan(record: Record, *, vehicle: AbstractVehicle | None = None, track: Track | None = None,
         modes: ModeCounts | None = None, dt: float = DEFAULT_DT,
         contact: ContactLaw | None = None, sensor_offset: float = 0.0, sensor_car: int = 0,
         wavelengths: Sequence[float] = DEFAULT_WAVELENGTHS,
         false_alarm_rate: float = DEFAULT_FALSE_ALARM_RATE,
         calibration_km: int = DEFAULT_CALIBRATION_KM, profile: str = "cosine",
         key: KeyLike | None = None, fit_detections: bool = True, bias: str = DEFAULT_BIAS,
         filters: Sequence[Filter] = (), progress: Callable[[str], object] | None = print) -> ScanResult:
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
    after detection. ``bias`` (``bias.BIAS_MODELS``): the accelerometer's bias
    profiled out of every window's statistic and fit (default: a bias drifting linearly),
    reported along the line (``info["bias"]``) and per fit (the rows' ``bias_*`` and
    ``drift_*`` columns). ``filters`` (``acquisition.Filter``): the acquisition's, applied
    to the templates, the noise spectra and the fits as the record had them.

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
        bias: the accelerometer's bias model.
        filters: the acquisition's filters.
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
    if record.runs_backwards:
        # a pass towards decreasing chainage: scanned in its mirror, where it runs forwards,
        # over the slabs mirrored with it; what it found put back in chainage
        about = record.mirror_point
        say(f"scan: {record.source} runs towards decreasing chainage: scanned in its mirror "
            f"x = {about:.6g} m - chainage")
        return _in_chainage(scan(
            record.mirrored(about), vehicle=vehicle,
            track=track.with_joint_at(about - track.x_start), modes=modes, dt=dt,
            contact=contact, sensor_offset=sensor_offset, sensor_car=sensor_car,
            wavelengths=wavelengths, false_alarm_rate=false_alarm_rate,
            calibration_km=calibration_km, profile=profile, key=key,
            fit_detections=fit_detections, bias=bias, filters=filters, progress=progress),
            about)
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
    count = profile_count(profile)
    bias_terms = bias_count(bias)
    _check_record(record)
    if not isinstance(vehicle, AbstractVehicle):
        raise ValueError(f"vehicle must be an AbstractVehicle (a Vehicle or a Train); got "
                         f"{type(vehicle).__name__}")
    vehicle.check_sensor(sensor_offset, sensor_car)
    rear = vehicle.wheelset_span

    # kinematics and windows, from one smooth motion over the whole record: the windows,
    # the speed bins and every window's fit follow it, not the positions' scatter
    raw = record
    record = record.smoothed()
    motion = record.motion
    t, x = record.time, record.position
    v = local_speed(t, x, span=0.5)
    v_lo, v_hi = float(v.min()), float(v.max())
    if v_lo <= 0.0:
        raise ValueError(f"{record.source}: the speed from position_m must stay positive; its "
                         f"smoothed value falls to {v_lo:.3g} m/s")
    reach = LEAD + 0.5 * float(wavelengths.max()) + rear + TAIL
    rate = 1.0 / float(np.median(np.diff(t)))
    n = int(math.ceil(reach / v_lo * rate))
    filters = tuple(filters)
    for flt in filters:
        if not isinstance(flt, Filter):
            raise ValueError(f"filters must be acquisition.Filter objects; got {flt!r}")
        flt.check_rate(rate)
    line = Line.of(record, n, v)
    for g0, g1 in line.gaps:
        say(f"scan: samples missing between t = {g0:.6g} s and {g1:.6g} s: skipped")
    for a, b in line.short:
        say(f"scan: {b - a} samples from t = {t[a]:.6g} s are fewer than a window ({n}): "
            "skipped")
    if not line.pieces:
        raise ValueError(f"{record.source}: the record is shorter than one window: a scan "
                         f"window holds {n} samples ({n / rate:.3g} s, {reach:.4g} m at "
                         f"{v_lo:.4g} m/s), the longest stretch without gaps "
                         f"{max(b - a for a, b in line.short)} samples")

    # templates and noise spectra: the same for every record with these speeds and layout
    model = ScanModel.build(line, n=n, rate=rate, reach=reach, wavelengths=wavelengths,
                            track=track, vehicle=vehicle, contact=contact,
                            sensor_offset=sensor_offset, sensor_car=sensor_car, modes=modes,
                            dt=dt, bias=bias_terms, filters=filters)
    say(f"scan: templates at {len(model.template_speeds)} speed(s) x {len(wavelengths)} "
        f"wavelengths, noise spectra at {model.n_bins}")
    say(f"scan: model parts in {model.seconds:.1f} s")

    # round 1: levels from every window; detect; round 2: levels clear of the detections
    t0 = time.perf_counter()
    settings = dict(calibration_km=calibration_km, false_alarm_rate=false_alarm_rate)
    key_cal1, key_cal2 = jax.random.split(key)
    levels = noise_levels(model, line)
    _check_sensor_floor(record, *levels, model.lam)
    noise = {"round_1": {"irregularity_scale": levels[0],
                         "sensor_std_m_s2": math.sqrt(levels[1])}}
    km = calibrate(model, line, levels, key_cal1, TEMPLATE_ERROR, **settings)
    limit = threshold(km, false_alarm_rate)
    found = detect(model, line, levels, limit, say=say)
    timing = []
    excluded = []
    if found.found:
        # where a detection's response is: its section, the vehicle over it, the ringing
        excluded = [(d.centre_m - 0.5 * d.wavelength_m,
                     d.centre_m + 0.5 * d.wavelength_m + rear + TAIL) for d in found.found]
        try:
            levels = noise_levels(model, line, excluded)
        except ValueError as err:
            say(f"scan: {err}; the first round's levels are kept")
        _check_sensor_floor(record, *levels, model.lam)
        km = calibrate(model, line, levels, key_cal2,
                       FIT_ERROR if fit_detections else TEMPLATE_ERROR, **settings)
        limit = threshold(km, false_alarm_rate)
        refine = refiner(model, line, count, say, timing) if fit_detections else None
        found = detect(model, line, levels, limit, refine=refine, say=say)
    noise["final"] = {"irregularity_scale": levels[0], "sensor_std_m_s2": math.sqrt(levels[1])}
    say(f"scan: {len(found.found)} detection(s) above LR {limit:.4g} (false-alarm rate "
        f"{false_alarm_rate:g} per km from {calibration_km} km of settlement-free records)")
    rows = []
    for d in found.found:
        row = {**d.row(), "false_alarm_probability": exceedance(km, d.statistic)}
        if d.fit is not None:
            row.update(fitted_columns(d.fit.result, d.fit.shift))
            if d.fit.result.bias:  # the bias is the one at the fit window's mean time
                k0 = d.fit.first
                row["bias_at_s"] = float(np.mean(t[k0:k0 + np.size(d.fit.result.measured)]))
            # the fit places the settlement on the smoothed positions: their error at the
            # moment the leading wheelset passes its centre moves it as much
            at = float(record.position_std(np.interp(row["centre_m"], x, t)))
            row["centre_m_std"] = math.hypot(row["centre_m_std"], at)
            row["position_std_m"] = at
        rows.append(row)
    # after the fits moved the detections' centres
    merged = [{"centre_m": peak.centre_m, "wavelength_m": peak.wavelength_m,
               "statistic": peak.statistic, "within": where,
               "detection_centre_m": rows[of]["centre_m"],
               "share": peak.statistic / found.found[of].statistic}
              for peak, of, where in found.merged]
    order = sorted(range(len(rows)), key=lambda i: found.found[i].centre_m)
    t_fits = float(np.sum(timing))
    t_detect = time.perf_counter() - t0 - t_fits
    info = {"rate_hz": rate, "window_samples": n, "window_s": n / rate, "lead_m": LEAD,
            "tail_m": TAIL, "wavelengths_m": [float(w) for w in wavelengths],
            "template_speeds_m_s": [float(s) for s in model.template_speeds],
            "speed_range_m_s": [v_lo, v_hi],
            "noise_bin_ranges_m_s": [list(r) for r in model.ranges],
            "template_amplitude_m": TEMPLATE_AMPLITUDE, "calibration_km": int(calibration_km),
            "length_km": line.length_km, "sensor_offset_m": float(sensor_offset),
            "sensor_car": int(sensor_car),
            "modes": list(dataclasses.astuple(modes)), "dt_s": dt,
            "skipped": [[float(t[a]), float(t[b - 1])] for a, b in line.short],
            "positions": {"error_m": motion.error, "stated": raw.position_error is not None,
                          "drift_m": raw.position_drift,
                          "scale_error": raw.position_scale_error,
                          "correlation_samples": motion.correlation,
                          "knot_spacing_s": motion.spacing,
                          "largest_smoothing_m": float(np.max(np.abs(raw.position - x)))},
            "bias": line_bias(model, line, levels, excluded),
            "filters": [flt.describe() for flt in model.acquisition],
            "merged_peaks": merged,
            "seconds": {"templates_and_noise_spectra": model.seconds,
                        "detection_and_calibration": t_detect, "fits": t_fits,
                        "total": time.perf_counter() - t_all}}
    return ScanResult([rows[i] for i in order], found.position, found.statistic,
                      found.wavelength, limit, float(false_alarm_rate),
                      [found.found[i].fit for i in order], noise, list(line.gaps), info,
                      model)


def _in_chainage(result: ScanResult, about: float) -> ScanResult:
    """A scan of a mirrored record (``Record.mirrored(about)``) in the line's chainage: every
    position ``about - x``, the detections and the statistic in rising chainage; the fits
    stay in the mirror they ran in (``info["mirror_m"]``)."""
    def back(v):
        return None if v is None else about - v

    order = np.argsort([-d["centre_m"] for d in result.detections], kind="stable")
    rows = [dict(result.detections[i]) for i in order]
    for row in rows:
        row["centre_m"], row["leftover_centre_m"] = (back(row["centre_m"]),
                                                     back(row["leftover_centre_m"]))
    merged = [{**q, "centre_m": back(q["centre_m"]),
               "detection_centre_m": back(q["detection_centre_m"])}
              for q in result.info["merged_peaks"]]
    info = {**result.info, "merged_peaks": merged, "direction": "decreasing chainage",
            "mirror_m": about}
    return dataclasses.replace(result, detections=rows, position=about - result.position[::-1],
                               statistic=result.statistic[::-1],
                               wavelength=result.wavelength[::-1],
                               fits=[result.fits[i] for i in order], info=info)


def _check_record(record: Record):
    if record.position is None:
        raise ValueError(f"{record.source}: a scan needs the position_m column (the leading "
                         "wheelset's position along the line)")
    if record.n_channels is not None:
        raise ValueError(f"{record.source} has {record.n_channels} acceleration channels; the "
                         "scan runs on one (its templates and noise model are one sensor's): "
                         "scan one channel, then fit each detection with every channel")
    if not np.ptp(record.acc) > 0.0:
        raise ValueError(f"{record.source}: carbody_acc_m_s2 is constant "
                         f"({float(record.acc[0])!r} m/s^2 throughout): a dead sensor or a blank "
                         "column, nothing to scan")


def _check_sensor_floor(record: Record, scale, sensor_var, lam):
    total = scale * float(np.mean(lam)) + sensor_var
    share = sensor_var / total if total > 0.0 else 0.0
    if not share >= MIN_SENSOR_SHARE:
        raise ValueError(
            f"{record.source}: the record holds no sensor noise the scan can measure (white "
            f"noise is {share:.2g} of its mean window variance; at least MIN_SENSOR_SHARE = "
            f"{MIN_SENSOR_SHARE:g} is needed to whiten by the noise model): a simulated record "
            "needs measurement noise (synth --noise)")

