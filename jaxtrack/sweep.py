"""Grids of runs: settlement amplitude x wavelength (x speed), vmapped, chunked and sharded.

Every case of a grid runs the static stage and the dynamics (contact failure)
and reduces to a few numbers (``SWEEP_METRICS``). Cases are evaluated as one
``vmap`` batch per chunk; the chunk size follows from a memory budget and the
compiled per-case footprint; each chunk's batch axis is sharded over all
devices (a 1-D ``Mesh``), so the same code runs on one device, several local
ones, or many hosts after ``jax.distributed.initialize()``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import Float, Int

from ._pytree import check_range, readable_errors
from ._types import RealArrayLike
from .contact import ContactLaw, ExactContact
from .dynamics import DEFAULT_DT, DEFAULT_SPEED, DEFAULT_X0, plan_run, simulate
from .metrics import unloading_rate, unsupported_length
from .modal import ModeCounts
from .scenario import Scenario, layout_for
from .settlement import CosineSettlement, check_on_track
from .stability import check_time_step
from .static import solve_static
from .track import AbstractTrack
from .vehicle import AbstractVehicle, Vehicle
from .wheelrail import Hertz

__all__ = ["SweepResult", "sweep", "settlement_limits", "SWEEP_METRICS", "DEFAULT_LIMITS",
           "ACC_LIMIT_METRIC"]

# name: unit of the SI value
SWEEP_METRICS = {
    "max_wheel_force": "N",
    "min_wheel_force": "N",
    "max_unloading_rate": "1",
    "max_carbody_acc": "m/s^2",  # at the body centre
    "max_carbody_acc_bogie": "m/s^2",  # on the floor over the bogies (the larger point)
    "max_rail_displacement": "m",
    "max_subgrade_force": "N",
    "static_max_gap": "m",
    "static_unsupported_length": "m",
    "result": "1",  # worst fixed_point.RESULTS code of the case's inner solves (0: all converged)
}

# Limits commonly applied to high-speed lines in Chinese practice (override as needed):
# wheel unloading rate dP/P <= 0.6 (GB/T 5599, TB 10761 running-safety criterion) and
# vertical car-body acceleration <= 1.3 m/s^2 (TB 10621 high-speed design code,
# ride-comfort criterion for the vertical direction). The acceleration is judged where
# the standards measure it, on the car-body floor over the bogies (GB/T 5599: 1 m
# inboard of each bogie centre), unfiltered: 2-3 times the body-centre value here.
ACC_LIMIT_METRIC = "max_carbody_acc_bogie"
DEFAULT_LIMITS = {"max_unloading_rate": 0.6, ACC_LIMIT_METRIC: 1.3}


DEFAULT_MEMORY_BUDGET = 2.0e9  # bytes a batch of runs may hold at once


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Metrics (SI) on the grid: each array has shape (n_speed, n_wavelength, n_amplitude)."""

    amplitudes: Float[np.ndarray, " n_amplitude"]
    """m, the settlement amplitudes of the grid."""
    wavelengths: Float[np.ndarray, " n_wavelength"]
    """m, the settlement wavelengths of the grid."""
    speeds: Float[np.ndarray, " n_speed"]
    """m/s, the speeds of the grid."""
    metrics: dict[str, Float[np.ndarray, "n_speed n_wavelength n_amplitude"]]
    """SI (see metrics)."""
    duration: float
    """s, common to every case."""
    seconds: float
    """Wall time of the sweep."""

    def rows(self) -> list[dict[str, float]]:
        """One dict per case, in the order speed, wavelength, amplitude."""
        out = []
        for i, v in enumerate(self.speeds):
            for j, s in enumerate(self.wavelengths):
                for k, a in enumerate(self.amplitudes):
                    row = {"speed": float(v), "wavelength": float(s), "amplitude": float(a)}
                    row.update({m: float(x[i, j, k]) for m, x in self.metrics.items()})
                    out.append(row)
        return out


@readable_errors
def sweep(
    amplitudes: RealArrayLike,
    wavelengths: RealArrayLike,
    speeds: RealArrayLike = (DEFAULT_SPEED,),
    *,
    track: AbstractTrack | None = None,
    vehicle: AbstractVehicle | None = None,
    centre: float = 70.0,
    base_track: AbstractTrack | None = None,
    contact: ContactLaw | None = None,
    x0: float | None = None,
    duration: float | None = None,
    dt: float = DEFAULT_DT,
    modes: ModeCounts | None = None,
    chunk_size: int | None = None,
    memory_budget: float = DEFAULT_MEMORY_BUDGET,
    progress: Callable[[str], None] | None = print,
) -> SweepResult:
    """Run every (speed, wavelength, amplitude) case (SI: m, m, m/s).

    ``vehicle`` is a ``Vehicle`` (default CRH3) or a ``Train``; metrics are taken
    over all its wheels and cars. Without a ``track``, the paper's layout is used,
    moved and lengthened for the vehicle as ``scenario.layout_for`` does (a single
    car: the 150 m track with a slab centred on ``centre``, x0 = 32.5 m); for a
    train the section centre moves forward with it. ``base_track``: the track that default
    layout starts from (another family's, ``track.TRACKS``; default ``Track()``).

    ``duration`` defaults to the longest any case needs (slowest speed, longest
    wavelength: the last wheelset 20 m past the section, at least 1 s), so all
    cases share one compiled program. ``chunk_size`` defaults to what fits
    ``memory_budget`` (bytes) by the compiled footprint of one case, rounded
    to a multiple of the device count.

    Args:
        amplitudes: (n_amplitude,) m, the settlement amplitudes (>= 0).
        wavelengths: (n_wavelength,) m, the cosine wavelengths (> 0).
        speeds: (n_speed,) m/s (> 0).
        track: the track; default the paper's layout (above), lengthened at its far
            end until the fastest case stays on it for the common duration.
        vehicle: a ``Vehicle`` or ``Train``; default CRH3.
        centre: m, the settlement's centre on the default layout.
        base_track: the track the default layout starts from.
        contact: the subgrade law; default ``ExactContact()``.
        x0: m, the leading wheelset at t = 0; default the layout's.
        duration: s, every case's run; default above.
        dt: s, the time step (checked against the stability limit).
        modes: the modal resolution; default ``track.default_modes()``.
        chunk_size: cases per vmapped batch; default what fits ``memory_budget``.
        memory_budget: bytes one batch may take.
        progress: called with a progress line per batch; None for silence.

    Returns:
        A ``SweepResult``: each metric an (n_speed, n_wavelength, n_amplitude) array.
    """
    amplitudes = _axis("amplitudes", amplitudes, lo=0.0, unit="m")
    wavelengths = _axis("wavelengths", wavelengths, lo=0.0, lo_open=True, unit="m")
    speeds = _axis("speeds", speeds, lo=0.0, lo_open=True, unit="m/s")
    vehicle = Vehicle() if vehicle is None else vehicle
    default_track = track is None
    if default_track:  # the paper's layout, lengthened for a train (scenario.layout_for)
        track, x_layout, centre = layout_for(vehicle, float(wavelengths.max()), centre,
                                             base=base_track)
        x0 = x_layout if x0 is None else x0
    x0 = DEFAULT_X0 if x0 is None else x0
    contact = ExactContact() if contact is None else contact
    hertz = Hertz.worn(float(vehicle.wheel_radius))
    longest = CosineSettlement(float(amplitudes.max()), float(wavelengths.max()), centre)
    if duration is None:  # the slowest case over the longest section
        duration = plan_run(track, vehicle, x0=x0, speed=float(speeds.min()), dt=dt,
                            section=longest.section, check=False).duration
    if default_track:
        track = _room_for_the_fastest(track, vehicle, x0=x0, speed=float(speeds.max()),
                                      dt=dt, duration=duration)
    modes = track.default_modes() if modes is None else modes
    # every section on the track, every run on the track, dt stable: checked once, in
    # plain mode, on the extreme cases (the vmapped cases are traced and skip it)
    check_on_track(longest, track)
    plan_run(track, vehicle, x0=x0, speed=float(speeds.max()), dt=dt, duration=duration)
    check_time_step(Scenario(track, vehicle, CosineSettlement(float(amplitudes.max()),
                                                              float(wavelengths.min()), centre),
                             speed=float(speeds.max()), contact=contact, hertz=hertz, x0=x0),
                    modes=modes, dt=float(dt))

    static = dict(centre=float(centre), modes=modes, dt=float(dt), duration=float(duration),
                  x0=float(x0))
    grid = np.stack(np.meshgrid(amplitudes, wavelengths, speeds, indexing="ij"), -1)
    cases = grid.transpose(2, 1, 0, 3).reshape(-1, 3)  # speed-major, then wavelength, amplitude
    params = (track, vehicle, contact, hertz)
    values, seconds = run_batched(params, static, cases, chunk_size, memory_budget, progress)
    shape = (speeds.size, wavelengths.size, amplitudes.size)
    metrics = {name: values[:, i].reshape(shape) for i, name in enumerate(SWEEP_METRICS)}
    return SweepResult(amplitudes, wavelengths, speeds, metrics, float(duration), seconds)


def _axis(name, values, *, lo, lo_open=False, unit=""):
    arr = np.atleast_1d(np.asarray(values, dtype=float))
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence; got shape {arr.shape}")
    check_range(name, arr, lo, lo_open=lo_open, unit=unit)
    if np.any(np.diff(arr) <= 0):
        raise ValueError(f"{name} must be strictly increasing; got {arr}")
    return arr


def _case(p, track, vehicle, contact, hertz, *, centre, modes, dt, duration, x0):
    """One case's metrics (the order of ``SWEEP_METRICS``); p = (amplitude, wavelength, speed)."""
    settlement = CosineSettlement(p[0], p[1], centre)
    # the grid was checked before running; a case's failures go to its "result" column
    r = simulate(Scenario(track, vehicle, settlement, speed=p[2], contact=contact, hertz=hertz,
                          x0=x0), modes=modes, dt=dt, duration=duration, throw=False)
    st = solve_static(track, settlement, contact=contact, throw=False)
    return jnp.stack([
        jnp.max(r.wheel_force), jnp.min(r.wheel_force), unloading_rate(r),
        jnp.max(jnp.abs(r.carbody_acc)), jnp.max(jnp.abs(r.carbody_acc_bogie)),
        jnp.maximum(jnp.max(r.rail_under_wheel), jnp.max(r.rail_field)),
        jnp.max(r.max_subgrade_force), jnp.max(st.gap),
        unsupported_length(st, (centre - 0.5 * p[1], centre + 0.5 * p[1])),
        jnp.maximum(r.result, st.result).astype(r.wheel_force.dtype),
    ])


# Module level, so repeated sweeps with the same layout reuse the compiled program.
# shard_map gives each device its own slice of the batch to vmap over, with no
# communication: sharding a plain vmap instead makes every while-loop predicate of
# the batched static solves an all-reduce across devices, and that hung on forced
# CPU devices.
@functools.partial(jax.jit, static_argnames=("mesh", "centre", "modes", "dt", "duration", "x0"))
def _batch(P, track, vehicle, contact, hertz, *, mesh, **static):
    def local(P):
        return jax.vmap(lambda p: _case(p, track, vehicle, contact, hertz, **static))(P)

    spec = PartitionSpec("batch")
    return jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)(P)


def _bytes_per_case(track, modes, duration, dt):
    """What one case holds at its peak, from the sizes of its largest arrays (bytes).

    The static stage's dense systems (everything above the base, condensed with
    all base columns at once), the modal static system and its Jacobian, the
    per-step series and the space-time fields; twice that for temporaries.
    """
    geo = track.geometry
    n_upper = track.static_unknowns
    m = geo.x_base.size
    n_track = track.modal_size(modes)
    steps = int(math.ceil(duration / dt))
    floats = (n_upper * (n_upper + m) + 3 * m * m + 3 * n_track * n_track + 18 * steps
              + (steps // 20 + 1) * (2 * geo.x_rail.size + m))
    return 2 * 8 * floats


def run_batched(params, static, cases, chunk_size, memory_budget, progress, *, batch=None,
                 label="sweep"):
    """``batch(cases, *params, mesh=, **static)`` over ``cases`` in chunks sized to the memory
    budget, each chunk's batch axis sharded over every device (and process)."""
    batch = _batch if batch is None else batch
    devices = np.asarray(jax.devices())
    mesh = Mesh(devices, ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    n_dev = devices.size
    if chunk_size is None:
        per_case = _bytes_per_case(params[0], static["modes"], static["duration"], static["dt"])
        chunk_size = int(max(1, memory_budget // per_case))
    check_range("chunk_size", chunk_size, 1)
    chunk = int(min(chunk_size, len(cases)))
    chunk = n_dev * math.ceil(chunk / n_dev)
    if n_dev > 1 and devices.flat[0].platform == "cpu":
        # Several CPU devices (forced host devices, for testing the sharding): with
        # more than one case per device the runtime hung (2 devices x 2 cases, no
        # CPU use), while one case per device and any batch on one device run.
        chunk = n_dev
    out = []
    t0 = time.perf_counter()
    for start in range(0, len(cases), chunk):
        block = cases[start:start + chunk]
        padded = np.concatenate([block, np.repeat(block[-1:], chunk - len(block), 0)])
        if jax.process_count() > 1:  # each process supplies its own shards of the global batch
            x = jax.make_array_from_callback(padded.shape, sharding, lambda i, a=padded: a[i])
        else:
            x = jax.device_put(padded, sharding)
        y = batch(x, *params, mesh=mesh, **static)
        if jax.process_count() > 1:
            from jax.experimental import multihost_utils

            y = multihost_utils.process_allgather(y, tiled=True)
        out.append(np.asarray(y)[:len(block)])
        if progress is not None:
            done = start + len(block)
            rate = done / (time.perf_counter() - t0)
            left = (len(cases) - done) / rate
            progress(f"{label}: {done}/{len(cases)} cases, {rate:.2f} cases/s, "
                     f"{left:.0f} s left")
    return np.concatenate(out), time.perf_counter() - t0


def _room_for_the_fastest(track, vehicle, *, x0, speed, dt, duration):
    """The default track lengthened by whole periods at its far end until the fastest case
    stays on it for the common duration (the slowest case's: at several speeds the
    fastest runs further than the layout, sized for one run past the section, holds)."""
    end = plan_run(track, vehicle, x0=x0, speed=speed, dt=dt, duration=duration,
                   check=False).end
    extra = max(0, math.ceil((end - track.x_end) / track.period - 1e-9))
    return track.with_periods(track.n_periods + extra) if extra else track


def settlement_limits(
    result: SweepResult, limits: dict[str, float] | None = None
) -> tuple[Float[np.ndarray, "n_speed n_wavelength"], Int[np.ndarray, "n_speed n_wavelength"]]:
    """Largest acceptable amplitude (m) for each (speed, wavelength): shape (n_speed, n_wavelength).

    Along the amplitude axis, the first grid point where any metric exceeds its
    limit; the limit amplitude is interpolated linearly between it and the
    point before (on the worst metric's ratio to its limit). Returns
    ``(amplitude, status)``; status 0: interpolated, 1: every grid amplitude
    passes (the value is the grid's largest, a lower bound), -1: the smallest
    grid amplitude already fails (the value is it, an upper bound).

    Args:
        result: a ``SweepResult``.
        limits: metric name -> its limit (SI); default ``DEFAULT_LIMITS``.

    Returns:
        ``(amplitude, status)``, each (n_speed, n_wavelength): m and the codes above.
    """
    limits = DEFAULT_LIMITS if limits is None else limits
    for name, value in limits.items():
        if name not in result.metrics:
            raise ValueError(f"limits: unknown metric {name!r}; known: {list(result.metrics)}")
        check_range(f"limits[{name!r}]", value, 0.0, lo_open=True)
    ratio = np.max(np.stack([result.metrics[n] / v for n, v in limits.items()]), axis=0)
    a = result.amplitudes
    amp = np.empty(ratio.shape[:2])
    status = np.zeros(ratio.shape[:2], int)
    for i in range(ratio.shape[0]):
        for j in range(ratio.shape[1]):
            r = ratio[i, j]
            bad = np.nonzero(r > 1.0)[0]
            if bad.size == 0:
                amp[i, j], status[i, j] = a[-1], 1
            elif bad[0] == 0:
                amp[i, j], status[i, j] = a[0], -1
            else:
                k = bad[0]
                amp[i, j] = a[k - 1] + (a[k] - a[k - 1]) * (1.0 - r[k - 1]) / (r[k] - r[k - 1])
    return amp, status
