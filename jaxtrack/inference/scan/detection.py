"""The scan's detection stage: the noise levels of a line, and its detections found greedily.

``Detection`` is one settlement found: where, how large and long its template says, its
statistic, how much of its response taking it out can leave (``error``), and its fit once
refined. ``detect`` passes them from the greedy search to the refinement and back.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ..bias import BIAS_MODELS, bias_basis
from ..bias import to_physical as bias_units
from ..noise import ml_levels
from .model import LEAD, TEMPLATE_AMPLITUDE
from .refinement import FIT_ERROR, DetectionFit

if TYPE_CHECKING:
    from .model import Line, ScanModel

__all__ = ["Detection", "detect", "noise_levels", "line_bias", "TEMPLATE_ERROR",
           "MAX_DETECTIONS_PER_KM"]

MAX_DETECTIONS_PER_KM = 50  # the greedy detection stops there at the latest
# How well a scaled template matches a settlement's response, relative: it misses the
# response's non-linearity in the amplitude (contact loss), the wavelength grid's spacing and
# the speed bin's width. Taken out, a detection leaves at most this share of its whitened
# size, so it lifts a peak within its reach by up to this share of its sqrt LR (same).
TEMPLATE_ERROR = 0.25


@dataclasses.dataclass(frozen=True)
class Detection:
    """A settlement the scan found (positions in the record's m)."""

    centre_m: float
    """m, its template's centre."""
    amplitude_mm: float
    """mm, its scaled template's amplitude."""
    wavelength_m: float
    """m, its template's wavelength."""
    statistic: float
    """Its window's likelihood ratio."""
    error: float
    """The share of its sqrt LR that taking it out can leave (TEMPLATE_ERROR, or FIT_ERROR
    once a converged fit took it out)."""
    fit: DetectionFit | None = None
    """Its fit (None: not fitted, or the fit failed)."""
    leftover_statistic: float = 0.0
    """The highest peak it left within a window's reach, off its place, once taken out."""
    leftover_centre_m: float | None = None
    """m, where (None: no peak there)."""

    def row(self) -> dict:
        """The settlements.csv columns before the fit's (and leftover_*)."""
        return {"centre_m": self.centre_m, "amplitude_mm": self.amplitude_mm,
                "wavelength_m": self.wavelength_m, "statistic": self.statistic,
                "leftover_statistic": self.leftover_statistic,
                "leftover_centre_m": self.leftover_centre_m}


def at_place(apart, wavelength_a, wavelength_b):
    """Whether two peaks ``apart`` m apart are at one place: within half their wavelengths."""
    return apart < 0.5 * (wavelength_a + wavelength_b)


def same(known: Detection, new: Detection, reach: float, threshold: float) -> bool:
    """Whether peak ``new`` is what detection ``known`` left: at its place (within half their
    wavelengths), or within a window's ``reach`` and under the threshold once the most that
    ``known`` can have left there (its ``error`` x its sqrt LR) is taken from it: the
    matched filter is linear in the record (sqrt LR, its positive part, subadditive), so what
    a detection leaves adds to the noise's peak in sqrt LR, by at most its whitened size."""
    apart = abs(known.centre_m - new.centre_m)
    return at_place(apart, known.wavelength_m, new.wavelength_m) or (
        apart < reach and math.sqrt(new.statistic)
        <= known.error * math.sqrt(known.statistic) + math.sqrt(threshold))


def _clear_windows(model: ScanModel, line: Line, excluded):
    """(first sample, noise bin) of each non-overlapping window whose span meets none of
    ``excluded`` (the stretches where a detection's response is)."""
    n, x = model.n, line.x
    for a, b in line.pieces:
        for k in range(a, b - n + 1, n):
            if any(x[k] <= e1 and x[k + n - 1] >= e0 for e0, e1 in excluded):
                continue
            yield k, int(model.window_bins(line, k, k + n)[0])


def noise_levels(model: ScanModel, line: Line, excluded=()):
    """ML levels (irregularity scale, sensor variance) over non-overlapping windows clear of
    ``excluded`` (the stretches where a detection's response is), pooled per speed bin and
    eigenvector: memory B x n, whatever the record's length."""
    n, U, y = model.n, model.U, line.y
    c2, counts = np.zeros_like(model.lam), np.zeros_like(model.lam)
    for k, bk in _clear_windows(model, line, excluded):
        c2[bk] += (U[bk].T @ y[k:k + n]) ** 2
        counts[bk] += 1.0
    if not counts.any():
        raise ValueError(f"{line.record.source}: no settlement-free window left to estimate "
                         "the noise levels from")
    used = counts[:, 0] > 0
    return ml_levels(c2[used], model.lam[used], counts=counts[used])


def line_bias(model: ScanModel, line: Line, levels, excluded=()) -> dict:
    """The accelerometer's bias along the line (scan.json): in each non-overlapping window
    clear of ``excluded``, the least-squares bias (at the window's middle) and drift, with
    their standard deviations under the noise model at ``levels``; summarised over the
    windows (median, least, greatest)."""
    if not model.bias:
        return {"model": "none"}
    n, y = model.n, line.y
    t = np.arange(n) / model.rate
    B, T = bias_basis(t, model.bias), bias_units(t, model.bias)
    values, stds = [], []
    for k, bk in _clear_windows(model, line, excluded):
        values.append(T @ (B.T @ y[k:k + n]))
        C = levels[0] * model.bias_R[bk] + levels[1] * np.eye(model.bias)
        stds.append(np.sqrt(np.diag(T @ C @ T)))
    out = {"model": BIAS_MODELS[model.bias], "windows": len(values),
           "description": "least squares in each settlement-free window; profiled out of the "
                          "statistic and the fits"}
    if not values:
        return out
    values, stds = np.array(values), np.array(stds)
    for j, name in enumerate(("bias_m_s2", "drift_m_s3")[:model.bias]):
        out[name] = {"median": float(np.median(values[:, j])), "min": float(values[:, j].min()),
                     "max": float(values[:, j].max())}
        out[f"{name}_std"] = float(np.median(stds[:, j]))
    return out


@dataclasses.dataclass(frozen=True)
class Detected:
    """What ``detect`` returns: the detections (in the order found), the statistic along
    the line before any was taken out, and the peaks merged into a detection."""

    found: list
    position: np.ndarray
    statistic: np.ndarray
    wavelength: np.ndarray
    merged: list
    """(peak, index of its detection in ``found``, "place" or "reach")."""


Refine = Callable[[Detection, tuple, int, object], "tuple | None"]


def detect(model: ScanModel, line: Line, levels, threshold: float, *,
           refine: Refine | None = None, say=lambda *a: None) -> Detected:
    """The statistic along the line, and detections found greedily: the highest window
    above ``threshold``, its response taken out of the record, the windows it overlaps
    evaluated again, until none is above. Taking each one out removes its side lobes (a
    template moved by the bogie distance still correlates with it). The response taken out
    is the scaled template's, or with ``refine(detection, piece, index, record)`` (it fits
    the detection on the record with the detections before it taken out; returns
    ``(DetectionFit, response over the window at index)`` or None) the fitted
    settlement's over the whole window."""
    n, x, y, M = model.n, line.x, line.y, model.M
    pieces, wavelengths, reach = line.pieces, model.wavelengths, model.reach
    H, E = model.filters(*levels)
    first, found, merged = [], [], []
    state = []
    for a, b in pieces:
        bins = model.window_bins(line, a, b)
        res = y[a:b].copy()
        st, which, amp = model.evaluate(res, bins, H, E, 0, b - a - n + 1)
        first.append((x[a:b - n + 1] + LEAD, st.copy(), wavelengths[which]))
        state.append([res, bins, st, which, amp])
    cap = MAX_DETECTIONS_PER_KM * max(1, int(math.ceil(line.length_km)))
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
        det = Detection(float(x[a + k] + LEAD), 1e3 * TEMPLATE_AMPLITUDE * c,
                        float(wavelengths[g]), float(st[k]), TEMPLATE_ERROR)
        response = c * M[bins[k], g]
        # what a detection leaves in the record, its model being only so exact, is that
        # detection, not another
        of = next((i for i, d in enumerate(found) if same(d, det, reach, threshold)), None)
        if of is not None:
            where = at_place(abs(found[of].centre_m - det.centre_m), found[of].wavelength_m,
                             det.wavelength_m)
            merged.append((det, of, "place" if where else "reach"))
        else:
            if refine is not None:
                residual = line.record.acc.copy()
                residual[a:pieces[p][1]] = res
                fitted = refine(det, pieces[p], a + k,
                                dataclasses.replace(line.record, acc=residual))
                if fitted is not None:
                    response = fitted[1]
                    # FIT_ERROR was measured on a converged fit
                    error = FIT_ERROR if fitted[0].result.converged else det.error
                    det = dataclasses.replace(det, fit=fitted[0], error=error)
            found.append(det)
        res[k:k + n] -= response
        s0, s1 = max(0, k - n + 1), min(st.size, k + n)
        st[s0:s1], which[s0:s1], amp[s0:s1] = model.evaluate(res, bins, H, E, s0, s1)
        if of is None:
            # the highest peak it left within reach, off its place (reported: how close to
            # the side-lobe rule's bound its leftovers come)
            apart = np.abs(x[a + s0:a + s1] + LEAD - det.centre_m)
            near = (apart < reach) & ~at_place(apart, det.wavelength_m,
                                               wavelengths[which[s0:s1]])
            j = int(np.argmax(np.where(near, st[s0:s1], -1.0)))
            if near[j]:
                found[-1] = dataclasses.replace(det, leftover_statistic=float(st[s0 + j]),
                                                leftover_centre_m=float(x[a + s0 + j] + LEAD))
    return Detected(found, np.concatenate([q[0] for q in first]),
                    np.concatenate([q[1] for q in first]),
                    np.concatenate([q[2] for q in first]), merged)
