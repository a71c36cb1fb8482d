"""The scan of repeated passes over one line: each pass scanned, the passes lined up on the
settlements they share, and each settlement fitted once over every pass that ran over it.

1. **Detection.** Each of the K passes is scanned (``scan``, detection only) at
   ``false_alarm_rate / (K + 1)``, and so is the passes' joint statistic (``joint``: one
   amplitude under every pass, generalised least squares over their matched filters with
   their correlation over one rail, thresholded on passes drawn over one rail): by the
   union bound, settlement-free line raises a false alarm in one of the K + 1 at most
   ``false_alarm_rate`` times per km, whatever their correlation. A settlement's
   ``false_alarm_probability`` is K + 1 times the smallest of its statistics' (at most 1).
   A joint peak more than a window's reach from every pass's detections is a settlement
   that none found alone; nearer, it is theirs (side lobes).
2. **Lining up.** A pass's chainage offset is what its positions need added to be the
   first pass's chainage. First the offset within ``MAX_OFFSET`` that puts the most of its
   detections at the place of one of the first pass's (``detection.at_place``), refined
   to their mean difference; then every joint fit that the first pass takes part in
   estimates it again with the settlement (``fit(align=True)``), and the pass's offset is
   the inverse-variance mean of those, with its standard deviation.
3. **Joint fits.** The detections of all passes, moved onto the first pass's chainage, are
   grouped by place (at most one per pass in a group, the strongest first); each group is
   fitted once, on the windows of every pass whose record covers it, whether that pass
   detected it or not, under one likelihood over the rail they all ran over
   (``passes.shared_noise_model``): one settlement, its centre in the chainage of the first
   pass fitted, with that pass's position error; where that is not the first pass, moved
   onto the first pass's chainage by its final offset, whose standard deviation is added
   (none where no joint fit with the first pass estimated it: the centre's std is then
   left empty).

What it leaves out: a settlement that only the joint statistic finds within a window's
reach of a detected one; passes towards decreasing chainage (refused: ``scan`` scans
each, ``fit`` fits passes in both directions together); a pass's offset that changes along the record, beyond what each settlement's
own fit estimates there; a settlement grown between passes (the network's business).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import jax
import numpy as np

from ...record import MAX_STEP_RATIO, Record
from .calibration import exceedance, threshold
from .detection import at_place
from .joint import calibrate_joint, joint_statistic, on_grid, pass_statistics, pick
from .model import CENTRE, TEMPLATE_AMPLITUDE, local_speed
from .pipeline import ScanResult, scan
from .refinement import (
    FIT_FTOL,
    FIT_LS_STEPS,
    FIT_MAX_REJECTIONS,
    cosine_start,
    fit_window,
    fitted_columns,
    window_experiment,
)

if TYPE_CHECKING:
    from ..._types import KeyLike
    from ...acquisition import Filter

__all__ = ["PassesScanResult", "scan_passes", "MAX_OFFSET"]

# The largest chainage offset between passes looked for (m): GNSS is off by metres at
# worst, an odometer re-set at the wrong kilometre post by tens
MAX_OFFSET = 30.0


@dataclasses.dataclass(frozen=True)
class PassesScanResult:
    """What a scan of repeated passes found. Positions in the first pass's chainage (m)."""

    detections: list
    """One dict per settlement: the settlements.csv columns of its joint fit (or of its
    strongest detection, unfitted), ``passes_detected`` and ``passes_fitted`` (0-based
    pass indices), ``statistic_per_pass`` (0 where a pass did not detect it),
    ``offsets_m`` and ``offsets_m_std`` (the fit's, per pass fitted), ``bias_per_pass``,
    ``joint_statistic`` (the passes' joint LR at its place)."""
    passes: list[ScanResult]
    """Each pass's own scan (at ``false_alarm_rate / (K + 1)``; / K without the joint
    statistic)."""
    offsets: np.ndarray
    """(K,) m added to each pass's positions to put them on the first pass's chainage."""
    offsets_std: np.ndarray
    """(K,) m, their standard deviations (NaN where no joint fit with the first pass
    estimated one: the matched detections' offset then stands, ~1 m)."""
    fits: list
    """Per settlement, its joint ``fitting.FitResult`` (None where not fitted)."""
    false_alarm_rate: float
    """Per km, asked for over all passes together."""
    info: dict
    """Settings and timings."""

    def rows(self) -> list:
        return [dict(d) for d in self.detections]


def scan_passes(records: Sequence[Record], *, false_alarm_rate: float | None = None,
                key: KeyLike | None = None, fit_detections: bool = True, joint: bool = True,
                filters: Sequence[Filter] | Sequence[Sequence[Filter]] = (),
                progress: Callable[[str], object] | None = print,
                **settings: Any) -> PassesScanResult:
    """Scan repeated passes over one line (see the module docstring).

    Args:
        records: two or more ``Record``s with ``position_m``, the passes, each in its own
            chainage (positions increasing).
        false_alarm_rate: false detections per km of settlement-free line allowed over all
            passes together (default ``scan``'s).
        key: a JAX PRNG key for the calibration draws (default ``PRNGKey(0)``), split
            over the passes.
        fit_detections: fit each settlement over the passes (False: detection and the
            matched detections' offsets only).
        joint: detect on the passes' joint statistic too (``joint``; False: on each
            pass's own alone, each at ``false_alarm_rate / K``).
        filters: the acquisition's filters, one sequence for every pass or one per pass.
        progress: called with progress lines (None: silent).
        **settings: ``scan``'s other arguments (vehicle, track, modes, dt, contact, sensor,
            wavelengths, calibration_km, bias), the same for every pass.

    Returns:
        A ``PassesScanResult``.
    """
    from .calibration import DEFAULT_CALIBRATION_KM, DEFAULT_FALSE_ALARM_RATE

    records = list(records)
    K = len(records)
    if K < 2:
        raise ValueError(f"scan_passes: repeated passes are two or more records; got {K}: "
                         "scan one record with scan()")
    profile = settings.pop("profile", "cosine")
    if profile != "cosine":
        raise ValueError("scan_passes fits each settlement with one cosine over the passes "
                         f"(their offsets estimated with it); got profile {profile!r}")
    backwards = [rec.source for rec in records if rec.runs_backwards]
    if backwards:
        raise ValueError(f"scan_passes: {', '.join(backwards)} run(s) towards decreasing "
                         "chainage; the passes' joint statistic and fits take every pass one "
                         "way: scan each pass with scan() (a pass the other way is scanned in "
                         "its mirror), and fit settlements over passes in both directions "
                         "with fit()")
    rate = DEFAULT_FALSE_ALARM_RATE if false_alarm_rate is None else float(false_alarm_rate)
    km = settings.get("calibration_km", DEFAULT_CALIBRATION_KM)
    tests = K + 1 if joint else K  # the passes' own statistics and the joint one
    if rate > 0.0 and math.floor(rate / tests * km) < 1:
        raise ValueError(f"false_alarm_rate: each of {tests} statistics ({K} passes"
                         f"{' and their joint one' if joint else ''}) is thresholded at "
                         f"{rate:g} / {tests} = {rate / tests:g} per km, which needs "
                         f"calibration_km >= {math.ceil(tests / rate)}; got {km}")
    per_pass = _per_pass_filters(filters, K)
    say = progress if progress is not None else (lambda *a, **k: None)
    keys = jax.random.split(jax.random.PRNGKey(0) if key is None else key, K + 1)
    results = []
    for p, (rec, k, flt) in enumerate(zip(records, keys, per_pass)):
        say(f"pass {p + 1} of {K} ({rec.source}): scanned at {rate / tests:g} false alarms per "
            "km")
        results.append(scan(rec, false_alarm_rate=rate / tests, key=k, fit_detections=False,
                            filters=flt, progress=_prefixed(say, f"  pass {p + 1}: "),
                            **settings))
    offsets, matched = _rough_offsets(results)
    for p in range(1, K):
        say(f"pass {p + 1}: offset {offsets[p]:+.2f} m from {matched[p]} detection(s) matched "
            "with the first pass's" if matched[p] else
            f"pass {p + 1}: no detection matches the first pass's; taken as located (offset 0)")
    groups = [(g[0][1], g) for g in _groups(results, offsets)]
    smoothed = [rec.smoothed() for rec in records]
    together = (_joint(results, smoothed, offsets, groups, keys[K], rate / tests, km, say)
                if joint else None)
    rows, fits = [], []
    estimates = [[] for _ in range(K)]
    for i, (lead, g) in enumerate(groups):
        row, fitted = _settlement(lead, g, results, smoothed, offsets, tests, fit_detections,
                                  say)
        if together is not None:
            row["joint_statistic"] = together["statistics"][i]
        rows.append(row)
        fits.append(fitted)
        if fitted is not None and fitted.offsets is not None and row["passes_fitted"][0] == 0:
            for p, o, sd in zip(row["passes_fitted"][1:], fitted.offsets, fitted.offsets_std):
                if sd > 0.0 and np.isfinite(sd):
                    estimates[p].append((offsets[p] + o, sd))
    final, final_std = offsets.copy(), np.full(K, np.nan)
    final_std[0] = 0.0
    for p in range(1, K):
        if estimates[p]:
            o, sd = np.array(estimates[p]).T
            w = 1.0 / sd ** 2
            final[p], final_std[p] = float(np.sum(w * o) / np.sum(w)), float(np.sqrt(1.0 / w.sum()))
    for row in rows:  # fitted without the first pass: onto its chainage by the final offset
        r = row["passes_fitted"][0] if row["passes_fitted"] else 0
        if r:
            row["centre_m"] += final[r] - offsets[r]
            row["centre_m_std"] = (math.hypot(row["centre_m_std"], final_std[r])
                                   if np.isfinite(final_std[r]) else None)
            if row["centre_m_std"] is None:
                say(f"scan: the settlement at {row['centre_m']:.1f} m was fitted without the "
                    f"first pass, and pass {r + 1}'s offset is not estimated: its centre's "
                    "standard deviation is unknown")
    order = sorted(range(len(rows)), key=lambda i: rows[i]["centre_m"])
    info = {"passes": [r.source for r in records], "false_alarm_rate_per_pass": rate / tests,
            "joint": None if together is None else together["info"],
            "offsets_m": final.tolist(),
            "offsets_m_std": [None if not np.isfinite(s) else float(s) for s in final_std],
            "matched_detections": matched,
            "seconds": {"passes": [r.info["seconds"]["total"] for r in results],
                        "joint_fits": float(sum(f.seconds for f in fits if f is not None))}}
    return PassesScanResult([rows[i] for i in order], results, final, final_std,
                            [fits[i] for i in order], rate, info)


def _prefixed(say, prefix):
    return lambda line, *a, **k: say(prefix + str(line), *a, **k)


def _per_pass_filters(filters, K):
    filters = list(filters)
    if filters and all(isinstance(f, (list, tuple)) for f in filters):
        if len(filters) != K:
            raise ValueError(f"filters: one sequence per pass, {K} passes; got {len(filters)}")
        return [tuple(f) for f in filters]
    return [tuple(filters)] * K


def _matches(ref, rows, offset):
    """The pairs ``(i, j)`` of ``ref``'s and ``rows``' detections at one place once ``rows``
    are moved by ``offset``, each used once, the strongest of ``rows`` first."""
    pairs, used = [], set()
    for j in sorted(range(len(rows)), key=lambda j: -rows[j]["statistic"]):
        b = rows[j]
        near = [(abs(a["centre_m"] - b["centre_m"] - offset), i) for i, a in enumerate(ref)
                if i not in used and at_place(abs(a["centre_m"] - b["centre_m"] - offset),
                                              a["wavelength_m"], b["wavelength_m"])]
        if near:
            i = min(near)[1]
            used.add(i)
            pairs.append((i, j))
    return pairs


def _rough_offsets(results):
    """``(offsets, matched)``: each pass's offset from its detections matched with the first
    pass's (0 where none match) and how many matched."""
    ref = results[0].detections
    offsets, matched = np.zeros(len(results)), [0] * len(results)
    for p, res in enumerate(results[1:], start=1):
        rows = res.detections
        best = (0, 0.0, 0.0)  # (matches, -spread, offset)
        for a in ref:
            for b in rows:
                o = a["centre_m"] - b["centre_m"]
                if abs(o) > MAX_OFFSET:
                    continue
                pairs = _matches(ref, rows, o)
                d = [ref[i]["centre_m"] - rows[j]["centre_m"] for i, j in pairs]
                score = (len(pairs), -float(np.ptp(d)) if d else 0.0, float(np.mean(d)))
                if score[:2] > best[:2]:
                    best = score
        offsets[p], matched[p] = best[2], best[0]
    return offsets, matched


def _groups(results, offsets):
    """The detections of every pass grouped by place on the first pass's chainage: lists of
    ``(pass, row)``, the group's strongest first, at most one per pass."""
    every = [(p, dict(row, centre_m=row["centre_m"] + offsets[p]))
             for p, res in enumerate(results) for row in res.detections]
    every.sort(key=lambda pr: -pr[1]["statistic"])
    groups = []
    for p, row in every:
        for g in groups:
            lead = g[0][1]
            if p not in {q for q, _ in g} and at_place(abs(lead["centre_m"] - row["centre_m"]),
                                                      lead["wavelength_m"], row["wavelength_m"]):
                g.append((p, row))
                break
        else:
            groups.append([(p, row)])
    return groups


def _settlement(lead, group, results, records, offsets, tests, fit_detections, say):
    """``(row, fit)``: the settlements.csv row and joint fit (None: not fitted) of a group of
    detections (``(pass, row)``, on the first pass's chainage; empty for a settlement that
    the joint statistic alone found) led by ``lead`` (its strongest detection's row)."""
    K = len(results)
    stats = [0.0] * K
    for p, row in group:
        stats[p] = float(row["statistic"])
    probability = min(1.0, tests * min([lead["false_alarm_probability"]]
                                       + [row["false_alarm_probability"] for _, row in group]))
    out = {k: lead[k] for k in ("centre_m", "amplitude_mm", "wavelength_m")}
    out.update(statistic=max(stats + [lead["statistic"]]), false_alarm_probability=probability,
               passes_detected=sorted(p for p, _ in group), statistic_per_pass=stats,
               passes_fitted=[], fit_converged=None)
    if not fit_detections:
        return out, None
    centre, wave = lead["centre_m"], lead["wavelength_m"]
    model = results[0].model
    period = float(model.track.period)
    shift = period * round((centre - CENTRE) / period)
    exps, used = [], []
    for p, (res, rec) in enumerate(zip(results, records)):
        first, n = fit_window(rec.position + offsets[p], centre, wave,
                              res.model.vehicle.wheelset_span)
        if first <= 0 or first + n >= rec.n or not _without_gaps(rec.time[first:first + n]):
            continue
        exps.append(window_experiment(res.model, rec, first, n, shift - offsets[p]))
        used.append(p)
    if not exps:
        say(f"scan: no pass covers the fit window of the settlement at {centre:.1f} m")
        return out, None
    from ..fitting import fit
    from ..profiles import CosineProfile

    prof = CosineProfile((max(float(e.coverage[0]) for e in exps),
                          min(float(e.coverage[1]) for e in exps)))
    start = cosine_start(prof, min(max(lead["amplitude_mm"] * 1e-3, 1e-4), 0.05), wave,
                         centre - shift)
    try:
        result = fit(exps if len(exps) > 1 else exps[0], prof, start=start, ftol=FIT_FTOL,
                     max_rejections=FIT_MAX_REJECTIONS, max_iter=FIT_LS_STEPS,
                     gls_starts=prof.basin_starts, align=len(exps) > 1, progress=None)
    except ValueError as err:
        say(f"scan: the joint fit of the settlement at {centre:.1f} m failed: {err}")
        return out, None
    say(f"scan: the settlement at {centre:.1f} m fitted over passes "
        f"{', '.join(str(p + 1) for p in used)} in {result.seconds:.1f} s")
    cols = fitted_columns(result, shift)
    out.update({k: v for k, v in cols.items() if not k.startswith(("bias", "drift"))})
    # the centre is in the chainage of the first pass fitted, as its positions place it
    ref = records[used[0]]
    at = float(ref.position_std(np.interp(out["centre_m"] - offsets[used[0]], ref.position,
                                          ref.time)))
    out.update(centre_m_std=math.hypot(out["centre_m_std"], at), position_std_m=at,
               passes_fitted=used,
               offsets_m=[float(offsets[p]) for p in used] if result.offsets is None else
               [float(offsets[used[0]])] + [float(offsets[p] + o) for p, o in
                                            zip(used[1:], result.offsets)],
               offsets_m_std=None if result.offsets_std is None else
               [0.0] + [float(s) for s in result.offsets_std],
               bias_per_pass=list(result.bias) if isinstance(result.bias, tuple) else
               [result.bias])
    return out, result


def _joint(results, records, offsets, groups, key, rate, km, say):
    """The passes' joint statistic (``joint``): its threshold, from passes drawn over one
    rail at ``rate`` per km; its value at each group's place (``statistics``); and the
    settlements it alone finds, more than a window's reach from every group (nearer, a peak
    is a detected settlement's side lobe), appended to ``groups`` as leads without
    detections."""
    models = [r.model for r in results]
    levels = [(r.noise_levels["final"]["irregularity_scale"],
               r.noise_levels["final"]["sensor_std_m_s2"] ** 2) for r in results]
    speeds = [float(np.median(local_speed(rec.time, rec.position, span=0.5))) for rec in records]
    # each pass located as a whole to its positions' error: the draws shift it that much
    align = [float(np.sqrt(np.mean(np.square(rec.position_std(rec.time))))) for rec in records]
    reach = min(m.reach for m in models)
    C, heights = calibrate_joint(models, levels, speeds, align, key, calibration_km=km,
                                 reach=reach)
    limit = threshold(heights, rate)
    grid, z, mu = on_grid([pass_statistics(m, rec, lv, o) for m, rec, lv, o in
                           zip(models, records, levels, offsets)],
                          min(v / m.rate for m, v in zip(models, speeds)))
    T, which, amp = joint_statistic(z, mu, C)
    waves = models[0].wavelengths
    statistics = []
    for lead, _ in groups:
        near = at_place(np.abs(grid - lead["centre_m"]), lead["wavelength_m"], waves[which])
        statistics.append(float(T[near].max()) if near.any() else 0.0)
    added = 0
    for k in pick(grid, T, reach, floor=limit):
        if any(abs(grid[k] - lead["centre_m"]) < reach for lead, _ in groups):
            continue
        groups.append(({"centre_m": float(grid[k]), "wavelength_m": float(waves[which[k]]),
                        "amplitude_mm": 1e3 * TEMPLATE_AMPLITUDE * float(amp[k]),
                        "statistic": float(T[k]),
                        "false_alarm_probability": exceedance(heights, float(T[k]))}, []))
        statistics.append(float(T[k]))
        added += 1
        say(f"scan: the passes' joint statistic finds a settlement at {grid[k]:.1f} m (LR "
            f"{T[k]:.4g}, threshold {limit:.4g}) that no pass found alone")
    G = len(waves)
    info = {"threshold": limit, "false_alarm_rate": rate, "calibration_km": int(km),
            "speeds_m_s": speeds, "alignment_std_m": align, "added": added,
            "wavelengths_m": [float(w) for w in waves],
            "mean_correlation": [float((C[g].sum() - np.trace(C[g]))
                                       / max(1, C[g].size - len(C[g]))) for g in range(G)],
            "description": "one amplitude under every pass, generalised least squares over "
                           "the passes' matched filters with their correlation over one rail; "
                           "threshold from passes drawn over one rail"}
    return {"statistics": statistics, "info": info}


def _without_gaps(t):
    steps = np.diff(t)
    return steps.size > 0 and float(steps.max()) <= MAX_STEP_RATIO * float(np.median(steps))
