"""Scalar read-outs of results, in SI, and the summaries the CLI writes (mm, kN)."""

from __future__ import annotations

import math

import numpy as np

from . import metrics
from .static import StaticResult, rail_deflection_at
from .track import AbstractTrack, Track

__all__ = ["centre_unsupported_length", "far_field_mask", "static_summary", "dynamic_summary",
           "leading_wheel_summary", "car_summaries", "fit_summary", "write_fit", "profile_name", "static_keys",
           "STATIC_KEYS",
           "DYNAMIC_KEYS", "RIDE_KEYS"]

def static_keys(track: AbstractTrack) -> tuple[str, ...]:
    """The keys of ``static_summary`` for a track of this family, in order: each layer's
    deflection at the section's centre, then the gap, the unsupported length and forces."""
    return tuple(f"{name}_centre_deflection_mm" for name in track.layer_names) + _AFTER_LAYERS


_AFTER_LAYERS = (
    "max_gap_mm",
    "centre_unsupported_length_m",
    "far_fastener_force_kN",
    "far_subgrade_force_kN",
    "max_fastener_force_kN",
    "min_fastener_force_kN",
    "max_subgrade_force_kN",
    "contact_iterations",
)
STATIC_KEYS = static_keys(Track())  # the paper's track's (CRTS I)

# a spring is "far" when it is this far from the settled section and from the track ends
FAR_DISTANCE = 20.0  # m


def centre_unsupported_length(result: StaticResult, x_centre: float) -> float:
    """Length (m) of the unsupported region that contains ``x_centre``.

    Its ends are the zero crossings of ``Z_b - Z_0``, interpolated linearly
    between the last unsupported and the first supported subgrade node.
    """
    x = np.asarray(result.x_base)
    g = np.asarray(result.z_base - result.settlement)
    i = int(np.argmin(np.abs(x - x_centre)))
    if g[i] > 0:
        return 0.0
    left = i
    while left > 0 and g[left - 1] <= 0:
        left -= 1
    right = i
    while right < x.size - 1 and g[right + 1] <= 0:
        right += 1

    def crossing(a, b):  # a unsupported, b supported
        return x[a] + (x[b] - x[a]) * (-g[a]) / (g[b] - g[a])

    lo = crossing(left, left - 1) if left > 0 else x[0]
    hi = crossing(right, right + 1) if right < x.size - 1 else x[-1]
    return float(hi - lo)


def far_field_mask(track: AbstractTrack, x, section) -> np.ndarray:
    """Springs in whole layout periods at least ``FAR_DISTANCE`` from the section and the
    ends.

    Averaging over whole periods removes the ripple that the layout (slab joints,
    sleepers) puts on the spring forces.
    """
    lo, hi = section if section is not None else (np.inf, -np.inf)
    keep = np.zeros(np.shape(x), bool)
    for k in range(track.n_periods):
        a = track.x_start + k * track.period
        b = a + track.period
        if a - track.x_start < FAR_DISTANCE or track.x_end - b < FAR_DISTANCE:
            continue
        if b > lo - FAR_DISTANCE and a < hi + FAR_DISTANCE:
            continue
        keep |= (x > a) & (x <= b)
    if not keep.any():
        raise ValueError(
            f"the track is too short for a far field: no whole layout period lies "
            f"{FAR_DISTANCE:g} m from both the settled section and the track ends"
        )
    return keep


def static_summary(result: StaticResult) -> dict:
    """The numbers of ``static.json`` (mm, kN, m; forces compression positive)."""
    track = result.track
    section = getattr(result.settlement_profile, "section", None)
    if section is not None:
        centre = float(0.5 * (section[0] + section[1]))
    else:
        centre = 0.5 * (track.x_start + track.x_end)
    f1 = np.asarray(result.fastener_force)
    f3 = np.asarray(result.subgrade_force)
    out = {"rail_centre_deflection_mm": float(rail_deflection_at(result, centre)) * 1e3}
    # every other layer at its node nearest the centre
    nodes = dict(result.layers, x_base=result.x_base, z_base=result.z_base)
    for name in track.layer_names[1:]:
        x, z = np.asarray(nodes[f"x_{name}"]), np.asarray(nodes[f"z_{name}"])
        out[f"{name}_centre_deflection_mm"] = float(z.flat[np.argmin(np.abs(x - centre))]) * 1e3
    x_base = np.asarray(result.x_base)
    out.update({
        "max_gap_mm": float(np.max(np.asarray(result.gap))) * 1e3,
        "centre_unsupported_length_m": centre_unsupported_length(result, centre),
        "far_fastener_force_kN": float(np.mean(f1[far_field_mask(track, np.asarray(result.x_rail), section)])) * 1e-3,
        "far_subgrade_force_kN": float(np.mean(f3[far_field_mask(track, x_base, section)])) * 1e-3,
        "max_fastener_force_kN": float(np.max(f1)) * 1e-3,
        "min_fastener_force_kN": float(np.min(f1)) * 1e-3,
        "max_subgrade_force_kN": float(np.max(f3)) * 1e-3,
        "contact_iterations": int(result.iterations),
    })
    return out


DYNAMIC_KEYS = (
    "static_wheel_load_kN",
    "max_wheel_force_kN",
    "min_wheel_force_kN",
    "leading_max_wheel_force_kN",
    "leading_min_wheel_force_kN",
    "max_carbody_acc_m_s2",
    "max_carbody_acc_bogie_m_s2",
    "max_rail_displacement_mm",
    "max_fastener_force_kN",
    "max_subgrade_force_kN",
)


# with random irregularity: the ride indices of the over-bogie points (the larger)
RIDE_KEYS = ("sperling_index_bogie", "weighted_rms_acc_bogie_m_s2")


def dynamic_summary(result, ride: bool = False) -> dict:
    """The numbers of one dynamic block of ``summary.json``: maxima over all wheels or
    points and the whole run (kN, mm, m/s^2; acceleration as an absolute value,
    unfiltered; "bogie": the floor points over the bogies). ``ride`` adds
    ``RIDE_KEYS`` (meaningful for runs with random irregularity)."""
    rail = max(float(np.max(result.rail_under_wheel)), float(np.max(result.rail_field)))
    lead = np.asarray(result.wheel_force)[:, 0]
    out = {
        "static_wheel_load_kN": float(np.max(result.static_wheel_load)) * 1e-3,
        "max_wheel_force_kN": float(np.max(result.wheel_force)) * 1e-3,
        "min_wheel_force_kN": float(np.min(result.wheel_force)) * 1e-3,
        "leading_max_wheel_force_kN": float(np.max(lead)) * 1e-3,
        "leading_min_wheel_force_kN": float(np.min(lead)) * 1e-3,
        "max_carbody_acc_m_s2": float(np.max(np.abs(result.carbody_acc))),
        "max_carbody_acc_bogie_m_s2": float(np.max(np.abs(result.carbody_acc_bogie))),
        "max_rail_displacement_mm": rail * 1e3,
        "max_fastener_force_kN": float(np.max(result.max_fastener_force)) * 1e-3,
        "max_subgrade_force_kN": float(np.max(result.max_subgrade_force)) * 1e-3,
    }
    if ride:
        out["sperling_index_bogie"] = float(metrics.sperling_index(result, "bogie"))
        out["weighted_rms_acc_bogie_m_s2"] = float(metrics.weighted_rms_acc(result, "bogie"))
    return out


def car_summaries(result) -> list:
    """Per car of a train (leading car first): its wheels' extreme forces and its car-body
    accelerations (kN, m/s^2, unfiltered maxima of the absolute value)."""
    cars = result.scenario.vehicle.n_cars or 1
    p = np.asarray(result.wheel_force).reshape(-1, cars, 4)
    centre = np.asarray(result.carbody_acc).reshape(-1, cars)
    bogie = np.asarray(result.carbody_acc_bogie).reshape(-1, cars, 2)
    return [{"car": k + 1,
             "max_wheel_force_kN": float(p[:, k].max()) * 1e-3,
             "min_wheel_force_kN": float(p[:, k].min()) * 1e-3,
             "max_carbody_acc_m_s2": float(np.abs(centre[:, k]).max()),
             "max_carbody_acc_bogie_m_s2": float(np.abs(bogie[:, k]).max())}
            for k in range(cars)]


def leading_wheel_summary(result) -> dict:
    """What the paper reads off its Fig. 12(a) and 13, for the leading wheelset (kN, mm)."""
    section = result.scenario.section
    x = np.asarray(result.wheel_x)[:, 0]
    p = np.asarray(result.wheel_force)[:, 0]
    z = np.asarray(result.rail_under_wheel)[:, 0]
    lo, hi = (float(v) for v in section)
    p0 = float(np.ravel(result.static_wheel_load)[0])
    near = (x > lo - 2.0) & (x < hi + 2.0)
    centre = 0.5 * (lo + hi)
    return {
        "unloading_kN": (p0 - float(np.min(p[near]))) * 1e-3,
        "peak_kN": float(np.max(p[near])) * 1e-3,
        "rail_before_section_mm": float(z[np.argmin(np.abs(x - (lo - 10.0)))]) * 1e3,
        "rail_at_centre_mm": float(z[np.argmin(np.abs(x - centre))]) * 1e3,
    }


def profile_name(profile) -> str:
    """The CLI's name of a fit profile: ``cosine``, ``cosines:K`` or ``free``."""
    from .inference.profiles import FreeProfile

    if isinstance(profile, FreeProfile):
        return "free"
    return "cosine" if profile.count == 1 else f"cosines:{profile.count}"


def fit_summary(result, exp, *, resolution: str, vehicle: str = "crh3") -> dict:
    """The numbers of ``fit.json``: mm and m; an undetermined standard deviation is None."""
    from .inference.profiles import FreeProfile

    window = result.profile.window
    passes = tuple(exp) if isinstance(exp, (tuple, list)) else (exp,)
    summary = {}
    if isinstance(result.profile, FreeProfile):
        summary.update(_free_summary(result))
    else:
        count = result.profile.count
        p, sd = result.params.reshape(count, 3), result.std.reshape(count, 3)
        scale = np.array([1e3, 1.0, 1.0])
        at = _position_std_at(passes, p[:, 2], lined_up=result.offsets is not None)
        if at is not None:  # the centre sits on the smoothed positions, as uncertain
            sd = sd.copy()
            sd[:, 2] = np.hypot(sd[:, 2], at)
            summary["position_std_m"] = float(at[0]) if count == 1 else at.tolist()
        for j, key in enumerate(("amplitude_mm", "wavelength_m", "centre_m")):
            vals = [_json_float(scale[j] * v) for v in p[:, j]]
            stds = [_json_float(scale[j] * v) for v in sd[:, j]]
            summary[key] = vals[0] if count == 1 else vals
            summary[key + "_std"] = stds[0] if count == 1 else stds
    first = passes[0]
    summary.update(
        loss=result.loss, data_loss=result.data_loss, residual_rms_m_s2=result.residual_rms,
        iterations=result.iterations, method=result.method, converged=bool(result.converged),
        stop_reason=result.reason,
        profile=profile_name(result.profile), window_m=[float(window[0]), float(window[1])],
        **_pass_summary(first),
        resolution=resolution, vehicle=vehicle, multi_starts=int(result.grid.shape[0]),
        seconds=result.seconds,
        # where the model's layout periods (CRTS I: slabs) begin, and how long they are
        layout_joint_m=float(first.track.x_start), layout_period_m=float(first.track.period),
    )
    summary.update(_noise_summary(result))
    # every pass's kinematics, noise and bias (one entry for a single record)
    noises = result.noise if isinstance(result.noise, tuple) else (result.noise,) * len(passes)
    biases = result.bias if isinstance(result.bias, tuple) else (result.bias,) * len(passes)
    summary["bias"] = _bias_summary(first, biases[0])
    shared = getattr(result.noise, "pass_sizes", ())  # one model of every pass: in "noise"
    summary["passes"] = [dict(source=e.record.source, samples=e.record.n, **_pass_summary(e),
                              noise=None if nm is None else
                              "shared: one irregularity under every pass (noise)" if shared
                              else nm.describe(),
                              bias=_bias_summary(e, b))
                         for e, nm, b in zip(passes, noises, biases)]
    if result.offsets is not None:  # fit(align=True): each later pass lined up on the first
        for entry, o, sd in zip(summary["passes"], [0.0, *result.offsets],
                                [0.0, *result.offsets_std]):
            entry.update(offset_m=float(o), offset_m_std=_json_float(sd))
    if result.channel_std is not None and not isinstance(result.profile, FreeProfile):
        summary["channels"] = _channel_summary(result, first)
    return summary


def _channel_summary(result, exp) -> dict:
    """What each channel of a several-channel record adds: its standard deviations alone
    beside those of all channels under one likelihood (mm, m)."""
    scale = np.tile([1e3, 1.0, 1.0], result.profile.count)
    names = [f"{key}_std" for key in ("amplitude_mm", "wavelength_m", "centre_m")]

    def stds(sd):
        sd = (scale * sd).reshape(result.profile.count, 3)
        return {name: (_json_float(sd[0, j]) if result.profile.count == 1
                       else [_json_float(v) for v in sd[:, j]]) for j, name in enumerate(names)}

    return {"joint": stds(result.std),
            "alone": [{"sensor_offset_m": float(offset), **stds(sd)}
                      for offset, sd in zip(exp.sensor_offset, result.channel_std)],
            "note": "each channel alone: its own block of the noise model and bias terms, at "
                    "the joint optimum and noise levels (the centre's std without the "
                    "positions' error); joint: every channel under one likelihood with the "
                    "cross-covariance of their irregularity responses"}


def _bias_summary(e, estimate) -> dict:
    if "channels" in estimate:  # a several-channel record: each accelerometer's own
        values = {"channels": [{k: _json_float(v) for k, v in c.items()}
                               for c in estimate["channels"]]}
    else:
        values = {k: _json_float(v) for k, v in estimate.items()}
    return {"model": e.bias, **values,
            **({"at_s": float(np.mean(e.record.elapsed)),
                "includes": "the noise model and the fitted settlement's uncertainty "
                            "(linearised); the bias at at_s after the first sample"}
               if estimate else {})}


def _position_std_at(passes, centres, *, lined_up=False):
    """m, the smoothed positions' standard deviation where the leading wheelset passes each
    of ``centres`` (m); over several passes that of their mean (each locates the settlement
    alike, with errors of its own), or, ``lined_up`` on the first pass (``fit(align=True)``:
    the centre is in that pass's chainage, the others' offsets estimated), the first pass's
    own. None when a pass has no positions (its speed and start were given)."""
    per_pass = []
    for e in passes[:1] if lined_up else passes:
        rec = e.record
        if rec.position is None:
            return None
        motion = rec.smoothed_motion()
        per_pass.append(rec.position_std(np.interp(e.chainage(np.asarray(centres)),
                                                   motion.position(rec.time), rec.time)))
    return np.sqrt(np.sum(np.square(per_pass), axis=0)) / len(per_pass)


def _pass_summary(e) -> dict:
    return dict(speed_kmh=3.6 * e.speed, speed_range_kmh=[3.6 * v for v in e.speed_range],
                acceleration_m_s2=e.acceleration, x0_m=float(e.chainage(e.x0)),
                direction="increasing chainage" if e.mirror is None else "decreasing chainage",
                sensor_offset_m=e.sensor_offset,
                sensor_car=e.sensor_car,
                band_hz=None if e.band is None else list(e.band),
                filters=[f.describe() for f in e.filters])


def _noise_summary(result) -> dict:
    """What the standard deviations include, the noise levels, and the white fit beside."""
    if result.noise is None:
        return {"noise": {"model": "white", "sensor_std_m_s2": result.residual_rms},
                "uncertainty": {
                    "short": "white noise only",
                    "includes": "white noise at the residual's variance, linearised at the "
                                "optimum (Gauss-Newton); the centre's also the smoothed "
                                "positions' error there (position_std_m)",
                    "excludes": "correlation in the residual (random track irregularity: "
                                "understates the error when the record holds any), model "
                                "error, local minima"}}
    noise = result.noise
    several = not isinstance(noise, tuple) and bool(noise.pass_sizes)
    shared = "" if not several else (
        "; several passes: one irregularity under every pass, their responses correlated "
        "where they ran over the same rail, how well their positions line up included")
    if result.offsets is not None:
        shared += ("; the passes lined up on the first (their offsets estimated with the "
                   "settlement): the centre is in its chainage, with its position error")
    repeats = "" if not several else (
        "; several passes: the irregularity's interaction with the settlement, which repeats "
        "in every pass over one rail (stds too small by up to 1.6x at 4 passes over a 10 mm "
        "settlement, benchmarks/bench_passes.py)")
    out = {"noise": noise.describe() if not isinstance(noise, tuple) else
           {"model": "independent passes", "per_pass": [m.describe() for m in noise]},
           "uncertainty": {
        "short": "irregularity response + sensor noise",
        "includes": "the car-body response to random track irregularity (correlated) and "
                    "white sensor noise, at their levels estimated from the record, "
                    "linearised at the optimum (generalised least squares, Gauss-Newton); "
                    "the centre's also the smoothed positions' error there "
                    f"(position_std_m){shared}",
        "excludes": "the uncertainty of the two noise levels, the response's change near "
                    "the settlement and with speed changes, wavelengths outside the PSD band, "
                    f"model error (vehicle and track parameters), local minima{repeats}"}}
    white = result.white
    if white is not None and not _is_free(result.profile):
        count = result.profile.count
        p, sd = white.params.reshape(count, 3), white.std.reshape(count, 3)
        scale = np.array([1e3, 1.0, 1.0])
        w = {}
        for j, key in enumerate(("amplitude_mm", "wavelength_m", "centre_m")):
            vals = [_json_float(scale[j] * v) for v in p[:, j]]
            stds = [_json_float(scale[j] * v) for v in sd[:, j]]
            w[key], w[key + "_std"] = (vals[0], stds[0]) if count == 1 else (vals, stds)
        out["white_fit"] = w
    return out


def _is_free(profile):
    from .inference.profiles import FreeProfile

    return isinstance(profile, FreeProfile)


def write_fit(out, result, exp, *, resolution: str, vehicle: str = "crh3",
              metadata: list | None = None, bootstrap=None) -> dict:
    """Write fit.json, profile.csv (free profiles) and the two PNGs into ``out``; the summary.
    ``metadata``: each record's sidecar (``RecordMetadata.describe``; None where it has none);
    ``bootstrap``: the fit's ``inference.bootstrap.Bootstrap``, if made."""
    import csv
    import json
    import pathlib

    from .inference.profiles import FreeProfile
    from .plotting import plot_fit_acceleration, plot_fit_profile

    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = fit_summary(result, exp, resolution=resolution, vehicle=vehicle)
    if metadata is not None and any(m is not None for m in metadata):
        summary["metadata"] = metadata[0] if len(metadata) == 1 else metadata
    if bootstrap is not None:
        summary["bootstrap"] = _bootstrap_summary(bootstrap, summary.get("position_std_m"))
    if isinstance(result.profile, FreeProfile):
        with open(out / "profile.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["x_m", "settlement_mm", "std_mm"])
            for x, z, sd in zip(result.profile.nodes, result.params, result.std):
                w.writerow([f"{x:.6g}", f"{1e3 * z:.6g}", f"{1e3 * sd:.6g}"])
    (out / "fit.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot_fit_acceleration(result, exp, out / "fit_acceleration.png")
    plot_fit_profile(result, out / "fit_profile.png")
    return summary


def _bootstrap_summary(boot, position_std) -> dict:
    """fit.json's ``bootstrap``: its stds in mm and m (the centre's with the positions' std,
    as the fit's), one per cosine, beside the linearised GLS ones at the same point."""
    count = boot.std.size // 3
    out = {"draws": int(boot.steps.shape[0]),
           "description": "linearised parametric bootstrap: fresh rails under every pass at "
                          "the fitted settlement, the full model (inference.bootstrap)"}
    at = np.atleast_1d(0.0 if position_std is None else position_std)
    for j, key in enumerate(("amplitude_mm", "wavelength_m", "centre_m")):
        for name, sd in (("", boot.std), ("gls_", boot.gls_std)):
            v = (1e3 if j == 0 else 1.0) * sd.reshape(count, 3)[:, j]
            if j == 2:
                v = np.hypot(v, at)
            out[f"{name}{key}_std"] = (_json_float(v[0]) if count == 1
                                       else [_json_float(x) for x in v])
    return out


def _json_float(v):
    """None for what JSON cannot hold (an undetermined parameter's infinite std)."""
    v = float(v)
    return v if math.isfinite(v) else None


def _free_summary(result):
    """Cosine-like read-outs of a free-form profile: peak, where, and how long the dip."""
    z, sd, x = result.params, result.std, result.profile.nodes
    k = int(np.argmax(z))
    above = z > 0.05 * z[k]
    i, j = k, k
    while i > 0 and above[i - 1]:
        i -= 1
    while j < len(z) - 1 and above[j + 1]:
        j += 1
    h = result.profile.h
    return {"amplitude_mm": 1e3 * float(z[k]), "amplitude_mm_std": _json_float(1e3 * sd[k]),
            "wavelength_m": float(x[j] - x[i] + 2 * h), "wavelength_m_std": None,
            "centre_m": float(x[k]), "centre_m_std": None}


SCAN_COLUMNS = ("centre_m", "centre_m_std", "amplitude_mm", "amplitude_mm_std", "wavelength_m",
                "wavelength_m_std", "statistic", "false_alarm_probability", "fit_converged",
                "bias_m_s2", "bias_m_s2_std", "drift_m_s3", "drift_m_s3_std")


def write_scan(out, result, record, *, resolution: str, vehicle: str = "crh3",
               metadata: dict | None = None) -> dict:
    """Write settlements.csv, scan.json and scan.png into ``out``; the summary. ``metadata``:
    the record's sidecar (``RecordMetadata.describe``)."""
    import csv
    import json
    import pathlib

    from .plotting import plot_scan

    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "settlements.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(SCAN_COLUMNS)
        for row in result.detections:
            w.writerow(["" if row.get(c) is None else
                        (row[c] if isinstance(row[c], bool) else f"{row[c]:.6g}")
                        for c in SCAN_COLUMNS])
    summary = {
        "record": record.source, "samples": record.n, "resolution": resolution,
        "vehicle": vehicle, "threshold_likelihood_ratio": result.threshold,
        "false_alarm_rate_per_km": result.false_alarm_rate,
        "detections": [{k: (_json_float(v) if isinstance(v, float) else v)
                        for k, v in row.items()} for row in result.detections],
        "noise": result.noise_levels,
        "gaps_s": [list(g) for g in result.gaps],
        **result.info,
        **({"metadata": metadata} if metadata is not None else {}),
    }
    (out / "scan.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot_scan(result, record, out / "scan.png")
    return summary


PASSES_COLUMNS = SCAN_COLUMNS + ("joint_statistic", "passes_detected", "passes_fitted")


def write_scan_passes(out, result, records, *, resolution: str, vehicle: str = "crh3",
                      metadata: list | None = None) -> dict:
    """Write a scan of repeated passes (``scan_passes``) into ``out``: settlements.csv (one
    row per settlement, its joint fit's columns, its joint statistic and the passes,
    1-based, that detected and fitted it), scan.json (those, each pass's offset and own scan) and one
    scan_passN.png per pass; the summary. ``metadata``: each record's sidecar or None."""
    import csv
    import json
    import pathlib

    from .plotting import plot_scan

    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)

    def cell(row, c):
        v = row.get(c)
        if c in ("passes_detected", "passes_fitted"):
            return ";".join(str(p + 1) for p in v)
        return "" if v is None else (v if isinstance(v, bool) else f"{v:.6g}")

    with open(out / "settlements.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(PASSES_COLUMNS)
        for row in result.detections:
            w.writerow([cell(row, c) for c in PASSES_COLUMNS])

    def clean(v):
        if isinstance(v, float):
            return _json_float(v)
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    passes = []
    for p, (res, rec) in enumerate(zip(result.passes, records)):
        passes.append({"record": rec.source, "samples": rec.n,
                       "offset_m": float(result.offsets[p]),
                       "offset_m_std": _json_float(float(result.offsets_std[p])),
                       "threshold_likelihood_ratio": res.threshold,
                       "false_alarm_rate_per_km": res.false_alarm_rate,
                       "detections": res.rows(), "noise": res.noise_levels,
                       "gaps_s": [list(g) for g in res.gaps],
                       **({"metadata": metadata[p]} if metadata and metadata[p] else {}),
                       **{k: v for k, v in res.info.items() if k != "merged_peaks"}})
        plot_scan(res, rec, out / f"scan_pass{p + 1}.png")
    summary = clean({
        "records": [r.source for r in records], "resolution": resolution, "vehicle": vehicle,
        "false_alarm_rate_per_km": result.false_alarm_rate,
        "detection": "each pass, and the passes' joint statistic where it was formed, at "
                     "false_alarm_rate / their number (union bound: their false alarms "
                     "together at most the rate asked for, whatever their correlation)",
        "positions": "the first pass's chainage: each pass's offset_m added to its positions",
        "detections": result.rows(), **result.info, "passes": passes})
    (out / "scan.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
