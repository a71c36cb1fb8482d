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

The stages, one module each: ``model`` (the frozen ``ScanModel``: templates, noise spectra,
window layout, the matched filter; ``Line``, the record as the stages read it),
``detection`` (noise levels, the greedy search, ``Detection`` records), ``calibration``
(the threshold), ``refinement`` (each detection's fit) and ``pipeline`` (``scan``, which
runs them in order); ``repeated`` scans repeated passes of one line (``scan_passes``).
"""


from .calibration import DEFAULT_CALIBRATION_KM, DEFAULT_FALSE_ALARM_RATE
from .detection import MAX_DETECTIONS_PER_KM, TEMPLATE_ERROR, Detection
from .model import (
    DEFAULT_WAVELENGTHS,
    LEAD,
    NOISE_SPEED_BIN,
    SCAN_SLABS,
    SPEED_BIN,
    TAIL,
    TEMPLATE_AMPLITUDE,
    Line,
    ScanModel,
)
from .pipeline import MIN_SENSOR_SHARE, ScanResult, scan
from .refinement import (
    FIT_ERROR,
    FIT_FREE_GLS_ROUNDS,
    FIT_FTOL,
    FIT_LEAD,
    FIT_LS_STEPS,
    FIT_MAX_REJECTIONS,
    FIT_QUANTUM,
    FIT_TAIL,
    DetectionFit,
)
from .repeated import MAX_OFFSET, PassesScanResult, scan_passes

__all__ = ["scan", "ScanResult", "scan_passes", "PassesScanResult", "MAX_OFFSET", "ScanModel",
           "Line", "Detection", "DetectionFit",
           "TEMPLATE_AMPLITUDE", "LEAD", "TAIL", "SPEED_BIN", "NOISE_SPEED_BIN",
           "DEFAULT_WAVELENGTHS", "SCAN_SLABS", "DEFAULT_FALSE_ALARM_RATE",
           "DEFAULT_CALIBRATION_KM", "MAX_DETECTIONS_PER_KM", "TEMPLATE_ERROR", "FIT_ERROR",
           "FIT_LEAD", "FIT_TAIL", "FIT_QUANTUM", "FIT_FTOL", "FIT_MAX_REJECTIONS",
           "FIT_LS_STEPS", "FIT_FREE_GLS_ROUNDS", "MIN_SENSOR_SHARE"]
