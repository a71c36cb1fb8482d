"""The scan's refinement stage: each detection fitted on the record's samples around it.

A detection's fit runs on a window from ``FIT_LEAD`` before its section until the rear
wheelset is ``FIT_TAIL`` past it, in the model track's coordinates (moved by whole
slabs), with the scan's noise spectrum at its speed; its fitted response is what the
detection stage takes out of the record.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from ...record import Record
from ...settlement import CosineSettlement, FreeFormSettlement, SettlementSum
from ..bias import BIAS_MODELS
from ..noise import NoiseModel
from .model import CENTRE

if TYPE_CHECKING:
    from ..fitting import FitResult
    from .detection import Detection
    from .model import Line, ScanModel

__all__ = ["DetectionFit", "refiner", "FIT_ERROR", "FIT_LEAD", "FIT_TAIL", "FIT_QUANTUM",
           "FIT_FTOL", "FIT_MAX_REJECTIONS", "FIT_LS_STEPS", "FIT_FREE_GLS_ROUNDS"]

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


@dataclasses.dataclass(frozen=True)
class DetectionFit:
    """A detection's fit: ``result`` on the record's samples ``first`` to ``first + n``, in
    model coordinates ``shift`` m behind the record's (whole slabs)."""

    result: FitResult
    first: int
    shift: float


def profile_count(profile):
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


def refiner(model: ScanModel, line: Line, count: int, say, timing: list):
    """The refinement stage as ``detect`` calls it: ``refine(detection, piece, index,
    record)`` fits the detection on ``record`` (the line's, the detections before it taken
    out): ``(DetectionFit, its response over the scan window at index)``, or None when the
    fit cannot take it (kept, and said). Each fit's wall time is appended to ``timing``."""
    def refine(det: Detection, piece, index, data):
        t_fit = time.perf_counter()
        bin_ = int(model.bin_of(np.log(np.interp(det.centre_m, line.x, line.v))))
        try:
            result = fit_detection(model, data, det, model.spectra[bin_], piece, count=count)
            out = response(model, data, index, result)
        except ValueError as err:
            say(f"scan: the fit of the detection at {det.centre_m:.1f} m failed: {err}")
            return None
        timing.append(time.perf_counter() - t_fit)
        say(f"scan fits: {len(timing)} done, {np.mean(timing):.1f} s each")
        return result, out

    return refine


def fit_detection(model: ScanModel, record: Record, det: Detection, spectrum, piece, *,
                  count: int) -> DetectionFit:
    """Fit one detection on the record's window around it, in the model track's coordinates:
    moved by whole slabs and cut to a whole number of ``FIT_QUANTUM`` samples, so that
    windows share a few layouts, each compiled once."""
    from ..fitting import fit
    from ..profiles import CosineProfile, FreeProfile

    centre, wave = det.centre_m, det.wavelength_m
    first, n = fit_window(record.position, centre, wave, model.vehicle.wheelset_span)
    if first < piece[0] or first + n > piece[1]:
        raise ValueError(f"its window (samples {first} to {first + n}) runs past the record's "
                         "end or a gap")
    period = float(model.track.period)
    shift = period * round((centre - CENTRE) / period)
    exp = window_experiment(model, record, first, n, shift)
    window = exp.record
    # the scan's spectrum at this speed: the fit re-estimates its levels on the window
    noise = NoiseModel.from_spectrum(window.elapsed, *spectrum,
                                     info={"psd": "Chinese high-speed ballastless, vertical "
                                                  "(paper Eq. 20)", "from": "scan"},
                                     bias=exp.bias_count)
    amplitude = min(max(det.amplitude_mm * 1e-3, 1e-4), 0.05)
    if count == 0:
        # nodes over twice the template's wavelength: room for a settlement up to ~twice as
        # long, started from the template's cosine
        lo, hi = exp.coverage
        prof = FreeProfile((max(lo, centre - shift - wave), min(hi, centre - shift + wave)))
        start = np.asarray(CosineSettlement(amplitude, wave, centre - shift)(
            jnp.asarray(prof.nodes)))
        result = fit(exp, prof, start=start, noise=noise, ftol=FIT_FTOL,
                     max_rejections=FIT_MAX_REJECTIONS, max_iter=FIT_LS_STEPS,
                     gls_rounds=FIT_FREE_GLS_ROUNDS, progress=None)
        return DetectionFit(result, first, shift)
    prof = CosineProfile(exp.coverage, count=count)
    start = cosine_start(prof, amplitude, wave, centre - shift) if count == 1 else None
    single = {"gls_starts": prof.basin_starts, "max_iter": FIT_LS_STEPS} if count == 1 else {}
    result = fit(exp, prof, start=start, noise=noise, ftol=FIT_FTOL,
                 max_rejections=FIT_MAX_REJECTIONS, progress=None, **single)
    return DetectionFit(result, first, shift)


def fit_window(position, centre: float, wave: float, span: float) -> tuple[int, int]:
    """``(first, n)``: the samples of a detection's fit, from ``FIT_LEAD`` before its section
    (``centre`` +- ``wave`` / 2, m) until the rear wheelset (``span`` m behind) is ``FIT_TAIL``
    past it, rounded up to whole ``FIT_QUANTUM`` samples; ``position`` (m) the record's."""
    first = int(np.searchsorted(position, centre - 0.5 * wave - FIT_LEAD))
    last = int(np.searchsorted(position, centre + 0.5 * wave + span + FIT_TAIL))
    return first, FIT_QUANTUM * int(math.ceil((last - first) / FIT_QUANTUM))


def cosine_start(prof, amplitude: float, wave: float, centre: float) -> np.ndarray:
    """A one-cosine fit's start from a detection's template: its amplitude (m), its
    wavelength and centre (m, model coordinates) moved inside ``prof``'s bounds."""
    lo, hi = (float(v) for v in prof.window)
    wl = min(max(wave, prof.wavelength_bounds[0] + 0.1), prof.wavelength_bounds[1] - 0.1)
    c = min(max(centre, lo + 0.5 * wl + 0.05), hi - 0.5 * wl - 0.05)
    return np.array([amplitude, wl, c])


def response(model: ScanModel, record: Record, index: int, fitted: DetectionFit):
    """(n,) the fitted settlement's response at the sensor over the scan window of
    ``model.n`` samples from ``index``: the record's own kinematics, the fit's coordinates."""
    exp = window_experiment(model, record, index, model.n, fitted.shift)
    settlement = fitted.result.settlement
    # less the run over level track, as the templates: one structure, one program
    return np.asarray(exp.predict(settlement)) - np.asarray(exp.predict(level(settlement)))


def window_experiment(model: ScanModel, record: Record, first: int, n: int, shift: float):
    """The ``Experiment`` of the record's samples ``first`` to ``first + n``, positions moved
    ``shift`` m (whole slabs) onto the model track."""
    from ..experiment import Experiment

    window = record.window(first + np.arange(n), shift, f"{record.source} from sample {first}")
    return Experiment.from_record(window, track=model.track, vehicle=model.vehicle,
                                  modes=model.modes, dt=model.dt, contact=model.contact,
                                  sensor_offset=model.sensor_offset, sensor_car=model.sensor_car,
                                  bias=BIAS_MODELS[model.bias], filters=model.acquisition)


def level(settlement):
    """The same profile at zero amplitude (cosines, sums of them, or the free form)."""
    if isinstance(settlement, SettlementSum):
        return SettlementSum(tuple(level(p) for p in settlement.parts))
    if isinstance(settlement, FreeFormSettlement):
        return dataclasses.replace(settlement, values=0.0 * settlement.values)
    return dataclasses.replace(settlement, amplitude=0.0 * settlement.amplitude)


def free_summary(nodes, depths):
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


def free_columns(result, shift):
    """The free form's summary columns and their linearised standard deviations
    (the fit's covariance of the nodal depths through the summary's finite-difference
    Jacobian)."""
    p, C = np.asarray(result.params), np.asarray(result.cov)
    nodes = np.asarray(result.profile.nodes)
    base = np.array(free_summary(nodes, p))
    eps = 1e-6 * max(float(np.max(np.abs(p))), 1e-4)
    J = np.empty((3, p.size))
    for i in range(p.size):
        d = np.zeros(p.size)
        d[i] = eps
        J[:, i] = (np.array(free_summary(nodes, p + d))
                   - np.array(free_summary(nodes, p - d))) / (2 * eps)
    sd = np.sqrt(np.clip(np.einsum("ki,ij,kj->k", J, C, J), 0.0, None))
    return {"amplitude_mm": 1e3 * base[0], "amplitude_mm_std": 1e3 * sd[0],
            "wavelength_m": base[2], "wavelength_m_std": sd[2],
            "centre_m": base[1] + shift, "centre_m_std": sd[1]}


def fitted_columns(result, shift):
    p, sd = np.asarray(result.params), np.asarray(result.std)
    out = {}
    if isinstance(result.settlement, FreeFormSettlement):
        out.update(free_columns(result, shift))
    elif p.size == 3:
        out.update(amplitude_mm=1e3 * p[0], amplitude_mm_std=1e3 * sd[0], wavelength_m=p[1],
                   wavelength_m_std=sd[1], centre_m=p[2] + shift, centre_m_std=sd[2])
    else:  # several cosines in one detection: the largest one's columns, the rest in fits
        big = int(np.argmax(p[0::3]))
        out.update(amplitude_mm=1e3 * p[3 * big], amplitude_mm_std=1e3 * sd[3 * big],
                   wavelength_m=p[3 * big + 1], wavelength_m_std=sd[3 * big + 1],
                   centre_m=p[3 * big + 2] + shift, centre_m_std=sd[3 * big + 2])
    if isinstance(result.bias, dict):
        out.update(result.bias)
    out["fit_converged"] = bool(result.converged)
    return {k: (float(v) if not isinstance(v, bool) else v) for k, v in out.items()}
