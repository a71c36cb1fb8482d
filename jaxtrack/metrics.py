"""Scalar metrics of a run, usable under ``grad``, ``jacfwd`` and ``vmap``.

Each peak has an exact version (``jnp.max``: its gradient flows through the one
time step and wheel where the peak sits) and a smooth one,
``smooth_max(x, scale) = scale * logsumexp(x / scale)``. The smooth maximum is
never below the exact one and at most ``scale * ln(n)`` above it for n
samples; in practice ``scale * ln(k)`` for the k samples within a few
``scale`` of the peak. Its gradient spreads over those samples, which keeps it
continuous when the peak jumps from one wheel or time to another. Default
scales (a few per cent of the quantity's range in the paper's example):
100 N for forces, 0.005 m/s^2 for accelerations, 0.001 for unloading rates.

Car-body acceleration is read at a measuring ``point``: ``"centre"`` (the body
centre) or ``"bogie"`` (the floor ``Vehicle.floor_inboard`` inboard of each
bogie centre, pitch included: the standards' points), optionally band-passed
first (``band``: a ``jaxtrack.ride.FILTERS`` name or (low, high) Hz). Ride
indices (Sperling's W, the ISO 2631-1 weighted r.m.s.) come from
``jaxtrack.ride`` on the same series.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import ride

__all__ = [
    "smooth_max",
    "peak_wheel_force",
    "peak_carbody_acc",
    "carbody_series",
    "sperling_index",
    "weighted_rms_acc",
    "unloading_rate",
    "rms_carbody_acc",
    "peak_subgrade_force",
    "unsupported_length",
    "FORCE_SCALE",
    "ACC_SCALE",
    "RATE_SCALE",
]

FORCE_SCALE = 100.0  # N
ACC_SCALE = 0.005  # m/s^2
RATE_SCALE = 0.001  # 1 (unloading rate is dimensionless)


def smooth_max(x, scale):
    """``scale * logsumexp(x / scale)`` over all elements: a smooth upper bound of max(x)."""
    return scale * jax.nn.logsumexp(jnp.ravel(x) / scale)


def _peak(x, smooth, scale):
    return smooth_max(x, scale) if smooth else jnp.max(x)


def peak_wheel_force(result, smooth=False, scale=FORCE_SCALE):
    """Largest wheel-rail force over all wheels and the run (N)."""
    return _peak(result.wheel_force, smooth, scale)


POINTS = ("centre", "bogie")


def carbody_series(result, point="centre", band=None):
    """Car-body vertical acceleration (m/s^2), time first: (nt, cars) at the centre or
    (nt, 2 cars) over the front and rear bogie of each car, band-passed to ``band`` when
    given (cars = 1 for a single vehicle)."""
    nt = result.t.shape[-1]
    if point == "centre":
        a = result.carbody_acc.reshape(nt, -1)
    elif point == "bogie":
        a = result.carbody_acc_bogie.reshape(nt, -1)
    else:
        raise ValueError(f"point must be one of {', '.join(POINTS)}; got {point!r}")
    return a if band is None else ride.band_pass(a, result.dt, band)


def peak_carbody_acc(result, smooth=False, scale=ACC_SCALE, point="centre", band=None):
    """Largest |car-body acceleration| (m/s^2) at ``point``, over both points for "bogie"."""
    a = carbody_series(result, point, band)
    return _peak(jnp.concatenate([a, -a]), smooth, scale)


def sperling_index(result, point="bogie", direction="vertical"):
    """Sperling's ride index W of the whole run, the larger of the points' (1)."""
    return jnp.max(ride.sperling_index(carbody_series(result, point), result.dt, direction))


def weighted_rms_acc(result, point="bogie"):
    """ISO 2631-1 Wk-weighted r.m.s. car-body acceleration, the larger of the points' (m/s^2)."""
    return jnp.max(ride.weighted_rms(carbody_series(result, point), result.dt))


def unloading_rate(result, smooth=False, scale=RATE_SCALE):
    """Largest wheel unloading rate (P0 - P) / P0 over wheels and time (1)."""
    rate = 1.0 - result.wheel_force / result.static_wheel_load
    return _peak(rate, smooth, scale)


def rms_carbody_acc(result):
    """Root mean square of the car-body acceleration over the run (m/s^2)."""
    return jnp.sqrt(jnp.mean(result.carbody_acc**2))


def peak_subgrade_force(result, smooth=False, scale=FORCE_SCALE):
    """Largest subgrade spring force over the track and the run (N)."""
    return _peak(result.max_subgrade_force, smooth, scale)


def unsupported_length(static_result, window=None, width=None):
    """Length (m) of subgrade without contact over the nodes in ``window = (lo, hi)`` (m,
    inclusive; all when None): each node counts its tributary length, wholly when the base
    does not press on the subgrade (``Z_b - Z_0 <= 0``), or by ``sigmoid(-(Z_b - Z_0) /
    width)`` when ``width`` (m) is given, which is smooth in every parameter and tends to
    the exact count as the width goes to 0. (The summaries' ``centre_unsupported_length_m``
    is another read-out: the contiguous region around the centre, its ends interpolated.)
    """
    g = static_result.z_base - static_result.settlement
    free = (g <= 0).astype(g.dtype) if width is None else jax.nn.sigmoid(-g / width)
    x = static_result.x_base
    if window is not None:
        free = jnp.where((x >= window[0]) & (x <= window[1]), free, 0.0)
    # half the distance to each neighbour; an end node its one spacing (on a uniform grid,
    # every node one spacing), whatever the family's node layout
    dx = jnp.diff(x)
    tributary = jnp.concatenate([dx[:1], 0.5 * (dx[1:] + dx[:-1]), dx[-1:]])
    return jnp.sum(tributary * free)
