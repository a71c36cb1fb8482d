"""Settlement parametrisations for the inverse solver, with physical bounds built in.

A profile maps an unconstrained vector ``theta`` (what the optimiser moves) to
physical parameters ``p`` (SI, what is reported) and ``p`` to a settlement
(``jaxtrack.settlement``). Bounds are enforced by the map, never by clipping:

* cosine amplitudes: ``scale * softplus(theta)`` (>= 0: a cosine settles, it
  does not heave; free-form nodes take the same bound on request);
* wavelengths: ``lo + (hi - lo) * sigmoid(theta)``;
* centres: a sigmoid over the positions that keep the whole section inside the
  fit window, so a cosine can never leave the record's coverage or the track.

``CosineProfile(window, count=K)`` is a sum of K cosines (paper Eq. 19), p laid out
as (A_1, s_1, c_1, A_2, ...); ``FreeProfile`` is a nodal, piecewise-linear profile
over the window with a curvature penalty.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._pytree import check_range, pytree_dataclass, static
from .._types import ArrayLike, RealArrayLike, RealScalarLike
from ..settlement import AbstractSettlement, CosineSettlement, FreeFormSettlement, SettlementSum

__all__ = ["AbstractProfile", "CosineProfile", "FreeProfile", "DEFAULT_WAVELENGTH_RANGE", "DEFAULT_NODE_SPACING",
           "DEFAULT_SMOOTHNESS", "BASIN_SCALES", "BASIN_OFFSETS"]

# Settlement wavelengths of practical interest on high-speed lines run from a few
# metres (a single slab) to a few tens of metres (culvert and bridge transitions).
DEFAULT_WAVELENGTH_RANGE = (3.0, 40.0)  # m
# A scale of 10 mm puts theta = 0 near the amplitudes the paper studies.
AMPLITUDE_SCALE = 0.010  # m
# The multi-start grid's amplitude: the middle of the paper's 0-20 mm range. fit judges
# each start at its best scale from a tenth to ten times this (fitting._grid_losses),
# so one value stands for the range. On the paper's example (docs/inverse.md)
# 4 and 16 mm, at twice the cost, ranked the best three shapes the same; one amplitude
# judged as given (unscaled) would have started at the wrong wavelength (14 m, not 8.5).
DEFAULT_GRID_AMPLITUDES = (0.008,)  # m
# A single cosine's GLS stage starts from the lowest of these amplitudes (x the least-
# squares optimum's) and centres (m from it) under the GLS objective (fit's gls_starts,
# CosineProfile.basin_starts; scan and `jaxtrack fit` pass them): a short settlement deeper
# than the slab can follow leaves it hanging, its response changes little with the
# amplitude, and the GLS objective has two basins that least squares does not tell apart
# (an 8 mm / 8.3 m settlement under four irregularity draws: least squares then GLS -29,
# +4, -19, -0.3 %; from the lowest of these starts +3, +3, +7, +1 %). The centre is in the
# grid because the whitened objective is sharp along it (0.4 m off costs ~40 in chi^2
# there). One batch of 39 plain runs.
BASIN_SCALES = (0.6, 0.75, 0.9, 1.0, 1.1, 1.25, 1.4, 1.6)
BASIN_OFFSETS = (-0.4, -0.2, 0.0, 0.2, 0.4)  # m
# Starts at exactly 0 m would be softplus(-inf); the smallest start is this (m).
_FLOOR = 1e-6
# Node spacing of the free-form profile: a fifth of a slab period, finer than the
# car body can resolve at any speed of interest (it filters above ~20 Hz).
DEFAULT_NODE_SPACING = 1.0  # m
# Weight (m) of the curvature penalty alpha * int Z''(x)^2 dx. On the two-bump twin
# experiment (docs/inverse.md) 30, 100 and 300 m gave profile errors of
# 5.7, 6.4 and 7.1 % of the peak (at a loss tolerance of 1e-9); 30 m needed over 200
# L-BFGS iterations, 100 m about 100 (about 70 at the default tolerance).
DEFAULT_SMOOTHNESS = 100.0  # m


def _softplus_inv(y):
    return y + np.log(-np.expm1(-y))


def _logit(u):
    return np.log(u) - np.log1p(-u)


def _check_window(window):
    lo, hi = window
    if isinstance(lo, jax.core.Tracer) or isinstance(hi, jax.core.Tracer):
        return lo, hi  # a traced window was checked when its profile was built
    lo, hi = float(lo), float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        raise ValueError(f"window must be [lo, hi] m with hi > lo; got {window!r}")
    return lo, hi


class AbstractProfile(abc.ABC):
    """What ``fitting.fit`` needs of a fit profile over ``window`` (lo, hi) m.

    Physical parameters ``p`` (SI, ``n_params`` of them, named ``names``) map to
    a settlement (``settlement(p)``, a ``settlement.AbstractSettlement``) and,
    through ``to_physical`` / ``to_unconstrained``, to unconstrained ones the
    optimiser moves freely (the bounds are built in, never clipped).
    ``penalty(p)`` is added to the loss; ``grid()`` gives multi-start points
    (n, n_params); ``describe(p)`` a one-line summary; ``shortest`` (m) the
    shortest feature it can represent, which the record must cover. Optional:
    ``scaled(p, c)``, the parameters of c times the settlement (with a penalty
    quadratic under that scaling), which lets ``fit`` judge each start at its
    best size.
    """

    window: tuple

    @property
    @abc.abstractmethod
    def n_params(self) -> int: ...

    @property
    @abc.abstractmethod
    def names(self) -> tuple: ...

    @property
    @abc.abstractmethod
    def shortest(self) -> float: ...

    @abc.abstractmethod
    def to_physical(self, theta: Float[ArrayLike, " n_params"]) -> Float[Array, " n_params"]: ...

    @abc.abstractmethod
    def to_unconstrained(self, p: RealArrayLike) -> Float[Array, " n_params"]: ...

    @abc.abstractmethod
    def settlement(self, p: Float[ArrayLike, " n_params"]) -> AbstractSettlement: ...

    @abc.abstractmethod
    def penalty(self, p: Float[ArrayLike, " n_params"]) -> Float[Array, ""]: ...

    @abc.abstractmethod
    def grid(self) -> Float[np.ndarray, "n n_params"]: ...

    @abc.abstractmethod
    def describe(self, p: RealArrayLike) -> str: ...


@pytree_dataclass
class CosineProfile(AbstractProfile):
    """A sum of ``count`` cosine settlements (Eq. 19), each inside ``window``.

    A pytree: ``window`` is its leaf, so fits over windows of the same length share
    one compiled program per layout (every detection of a scan); the rest is static.
    """

    window: tuple
    """(lo, hi) m: every cosine's section lies inside."""
    count: int = static(1)
    """Cosines summed."""
    wavelength_range: tuple = static(DEFAULT_WAVELENGTH_RANGE)
    """(shortest, longest) m allowed."""
    amplitude_scale: float = static(AMPLITUDE_SCALE)
    """m, an amplitude's unit in the optimiser."""

    def __post_init__(self):
        lo, hi = _check_window(self.window)
        check_range("count", self.count, 1)
        wl, wh = (float(v) for v in self.wavelength_range)
        # plain tuples of floats: the static fields are hashed and compared by value
        object.__setattr__(self, "window", (lo, hi))
        object.__setattr__(self, "wavelength_range", (wl, wh))
        check_range("wavelength_range[0]", wl, 0.0, lo_open=True, unit="m")
        check_range("wavelength_range[1]", wh, wl, lo_open=True, unit="m")
        if wl >= hi - lo:
            raise ValueError(
                f"the fit window [{lo:g}, {hi:g}] m is {hi - lo:g} m long; it must be longer "
                f"than the shortest wavelength, {wl:g} m (wavelength_range)")
        check_range("amplitude_scale", self.amplitude_scale, 0.0, lo_open=True, unit="m")

    @property
    def n_params(self) -> int:
        return 3 * self.count

    @property
    def names(self) -> tuple:
        base = ("amplitude", "wavelength", "centre")
        if self.count == 1:
            return base
        return tuple(f"{n}_{k + 1}" for k in range(self.count) for n in base)

    @property
    def shortest(self) -> float:
        return self.wavelength_bounds[0]

    @property
    def wavelength_bounds(self) -> tuple[float, float]:
        """The wavelength range actually allowed: capped at the window length."""
        lo, hi = _check_window(self.window)
        wl, wh = (float(v) for v in self.wavelength_range)
        if isinstance(lo, jax.core.Tracer) or isinstance(hi, jax.core.Tracer):
            return wl, jnp.minimum(wh, hi - lo)
        return wl, min(wh, hi - lo)

    def to_physical(self, theta: Float[ArrayLike, " n_params"]) -> Float[Array, " n_params"]:
        lo, hi = _check_window(self.window)
        wl, wh = self.wavelength_bounds
        t = jnp.reshape(theta, (self.count, 3))
        amp = self.amplitude_scale * jax.nn.softplus(t[:, 0])
        wave = wl + (wh - wl) * jax.nn.sigmoid(t[:, 1])
        centre = lo + 0.5 * wave + (hi - lo - wave) * jax.nn.sigmoid(t[:, 2])
        return jnp.stack([amp, wave, centre], axis=1).ravel()

    def to_unconstrained(self, p: RealArrayLike) -> Float[Array, " n_params"]:
        """The inverse map; raises if ``p`` lies outside the bounds."""
        lo, hi = _check_window(self.window)
        wl, wh = self.wavelength_bounds
        p = np.asarray(p, float).reshape(self.count, 3)
        amp, wave, centre = p[:, 0], p[:, 1], p[:, 2]
        check_range("start amplitude", amp, 0.0, unit="m")
        check_range("start wavelength", wave, wl, wh, lo_open=True, hi_open=True, unit="m")
        for w, c in zip(wave, centre):
            check_range(f"start centre (wavelength {w:g} m)", c, lo + 0.5 * w, hi - 0.5 * w,
                        lo_open=True, hi_open=True, unit="m")
        t_amp = _softplus_inv(np.maximum(amp, _FLOOR) / self.amplitude_scale)
        t_wave = _logit((wave - wl) / (wh - wl))
        t_centre = _logit((centre - lo - 0.5 * wave) / (hi - lo - wave))
        return jnp.asarray(np.stack([t_amp, t_wave, t_centre], axis=1).ravel())

    def settlement(self, p: Float[ArrayLike, " n_params"]) -> AbstractSettlement:
        parts = tuple(CosineSettlement(p[3 * k], p[3 * k + 1], p[3 * k + 2])
                      for k in range(self.count))
        return parts[0] if self.count == 1 else SettlementSum(parts)

    def penalty(self, p: Float[ArrayLike, " n_params"]) -> Float[Array, ""]:
        return jnp.zeros((), jnp.result_type(p))

    def scaled(self, p: Float[ArrayLike, " n_params"],
               c: RealScalarLike) -> Float[Array, " n_params"]:
        """``p`` with every amplitude times ``c`` (the settlement times c)."""
        return jnp.asarray(p).reshape(self.count, 3).at[:, 0].multiply(c).ravel()

    def grid(self, amplitudes: Sequence[float] = DEFAULT_GRID_AMPLITUDES, n_wavelengths: int = 4,
             n_centres: int = 12) -> Float[np.ndarray, "n n_params"]:
        """Multi-start points (n, n_params) in physical units.

        One cosine: every amplitude x wavelength (geometric over the bounds)
        x centre (evenly over the window). K cosines: the same amplitudes and
        wavelengths for all K, with the K centres spread evenly over the window and
        shifted together through n_centres offsets. ``fit`` judges each start at
        its best scale (``fitting._grid_losses``), so one amplitude is enough.
        """
        lo, hi = _check_window(self.window)
        wl, wh = self.wavelength_bounds
        waves = np.geomspace(wl, wh, n_wavelengths + 2)[1:-1]
        rows = []
        for a in amplitudes:
            for w in waves:
                span = hi - lo - w
                for j in range(n_centres):
                    shift = (j + 0.5) / n_centres
                    fracs = (np.arange(self.count) + shift) / self.count
                    rows.append(np.ravel([[a, w, lo + 0.5 * w + span * f] for f in fracs]))
        return np.asarray(rows)

    def basin_starts(self, p: RealArrayLike) -> Float[np.ndarray, "n 3"]:
        """Starts (39, 3) around one cosine's ``p`` for ``fit(gls_starts=)``: amplitude x
        ``BASIN_SCALES``, centre + ``BASIN_OFFSETS``, the wavelength kept; ``p`` itself left
        out. Some may lie outside the bounds (``fit`` leaves those out)."""
        if self.count != 1:
            raise ValueError(f"basin_starts is for one cosine; this profile has count = "
                             f"{self.count}")
        a, w, c = np.asarray(p, float).reshape(3)
        return np.array([[s * a, w, c + dc] for s in BASIN_SCALES for dc in BASIN_OFFSETS
                         if (s, dc) != (1.0, 0.0)])

    def describe(self, p: RealArrayLike) -> str:
        p = np.asarray(p).reshape(self.count, 3)
        return "; ".join(f"A {1e3 * a:.3f} mm, s {w:.3f} m, c {c:.3f} m" for a, w, c in p)


@dataclasses.dataclass(frozen=True)
class FreeProfile(AbstractProfile):
    """Nodal settlement over ``window`` (zero at its ends), penalised by its curvature.

    ``p`` holds the settlement (m) at the interior nodes, ``spacing`` apart (as
    near as divides the window). The penalty is ``smoothness * int Z''^2 dx``
    (``smoothness`` in m; the data term it is added to is dimensionless).
    Values are relative to the track ends and may be negative (heave) unless
    ``nonnegative``: the softplus bound flattens the loss wherever a node
    reaches 0, and on the two-bump twin it left L-BFGS far from the optimum
    after 200 iterations (profile error 20 % of the peak against 6 % without).
    """

    window: tuple
    """(lo, hi) m: the stretch the nodes span; the settlement is zero at its ends."""
    spacing: float = DEFAULT_NODE_SPACING
    """m, between the nodes (as near as divides the window)."""
    smoothness: float = DEFAULT_SMOOTHNESS
    """m, the curvature penalty's weight: ``smoothness * int Z''^2 dx``."""
    value_scale: float = 0.001
    """m, a nodal value's unit in the optimiser."""
    nonnegative: bool = False
    """Bound the nodal values to >= 0 (softplus: no heave)."""

    def __post_init__(self):
        lo, hi = _check_window(self.window)
        object.__setattr__(self, "window", (lo, hi))  # hashable (see CosineProfile)
        check_range("spacing", self.spacing, 0.0, 0.5 * (hi - lo), lo_open=True, unit="m")
        check_range("smoothness", self.smoothness, 0.0, unit="m")
        check_range("value_scale", self.value_scale, 0.0, lo_open=True, unit="m")

    @property
    def n_params(self) -> int:
        lo, hi = _check_window(self.window)
        return max(int(round((hi - lo) / self.spacing)), 2) - 1

    @property
    def nodes(self) -> np.ndarray:
        lo, hi = _check_window(self.window)
        return np.linspace(lo, hi, self.n_params + 2)[1:-1]

    @property
    def h(self) -> float:
        lo, hi = _check_window(self.window)
        return (hi - lo) / (self.n_params + 1)

    @property
    def shortest(self) -> float:
        """Two node spacings: the shortest dip the nodes can draw."""
        return 2.0 * self.h

    @property
    def names(self) -> tuple:
        return tuple(f"z_{k + 1}" for k in range(self.n_params))

    def to_physical(self, theta: Float[ArrayLike, " n_params"]) -> Float[Array, " n_params"]:
        if self.nonnegative:
            return self.value_scale * jax.nn.softplus(theta)
        return self.value_scale * theta

    def to_unconstrained(self, p: RealArrayLike) -> Float[Array, " n_params"]:
        p = np.asarray(p, float)
        if not self.nonnegative:
            check_range("start settlement", p, unit="m")
            return jnp.asarray(p / self.value_scale)
        check_range("start settlement", p, 0.0, unit="m")
        return jnp.asarray(_softplus_inv(np.maximum(p, _FLOOR) / self.value_scale))

    def settlement(self, p: Float[ArrayLike, " n_params"]) -> AbstractSettlement:
        lo, hi = _check_window(self.window)
        return FreeFormSettlement(p, start=lo, stop=hi)

    def penalty(self, p: Float[ArrayLike, " n_params"]) -> Float[Array, ""]:
        z = jnp.concatenate([jnp.zeros(1), p, jnp.zeros(1)])
        d2 = z[:-2] - 2.0 * z[1:-1] + z[2:]
        return self.smoothness * jnp.sum(d2**2) / self.h**3

    def scaled(self, p: Float[ArrayLike, " n_params"],
               c: RealScalarLike) -> Float[Array, " n_params"]:
        """``p`` times ``c``; the penalty is quadratic in p."""
        return jnp.asarray(p) * c

    def grid(self, amplitudes: Sequence[float] = DEFAULT_GRID_AMPLITUDES, n_wavelengths: int = 4,
             n_centres: int = 12) -> Float[np.ndarray, "n n_params"]:
        """Multi-start points: the one-cosine grid sampled at the nodes."""
        cos = CosineProfile(self.window)
        P = cos.grid(amplitudes, n_wavelengths, n_centres)
        return np.asarray([np.asarray(cos.settlement(q)(jnp.asarray(self.nodes))) for q in P])

    def describe(self, p: RealArrayLike) -> str:
        p = np.asarray(p)
        k = int(np.argmax(p))
        return f"peak {1e3 * p[k]:.3f} mm at {self.nodes[k]:.2f} m"
