"""Ritz modal bases of the track layers (paper Eqs. 13-14).

Rail and base: simply supported beams over the track, sine modes. Slabs:
free-free beams, two rigid-body modes plus the elastic modes with
``cos(b) cosh(b) = 1``. All modes are mass-normalised (unit modal mass), so the
modal equations read ``q'' + w^2 q = (modal force)``.

Mode counts are static; they follow from cut-offs (``ModeCounts.for_track``).
Shapes depend only on the layout (numpy, static); the normalisation and the
frequencies depend on masses and stiffnesses (JAX, differentiable).
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from ._pytree import check_range, pytree_dataclass, static

__all__ = ["ModeCounts", "free_free_roots", "free_free_shapes", "DEFAULT_RAIL_WAVELENGTH",
           "DEFAULT_BASE_WAVELENGTH", "DEFAULT_SLAB_ELASTIC_MODES"]

# Shortest modal wavelength kept in the rail: twice the fastener spacing, so the
# rail can bend between fasteners (Zhai's usual choice: modes up to the number
# of sleeper/fastener bays). Convergence study: README and tests/test_dynamics.py.
DEFAULT_RAIL_WAVELENGTH = 1.25  # m
# The base is 17x stiffer than the rail and carries no point load; bending
# shorter than a few metres is not excited.
DEFAULT_BASE_WAVELENGTH = 2.5  # m
# Elastic free-free modes per slab (first at 30 Hz, sixth at 560 Hz).
DEFAULT_SLAB_ELASTIC_MODES = 6


@pytree_dataclass
class ModeCounts:
    rail: int = static(240)
    slab: int = static(2 + DEFAULT_SLAB_ELASTIC_MODES)  # including the 2 rigid-body modes
    base: int = static(120)

    def __post_init__(self):
        check_range("ModeCounts.rail", self.rail, 1)
        check_range("ModeCounts.slab", self.slab, 2)
        check_range("ModeCounts.base", self.base, 1)

    @classmethod
    def for_track(cls, track, rail_wavelength=DEFAULT_RAIL_WAVELENGTH,
                  base_wavelength=DEFAULT_BASE_WAVELENGTH,
                  slab_elastic_modes=DEFAULT_SLAB_ELASTIC_MODES):
        """Counts from the shortest modal wavelengths kept (m): mode k has wavelength 2L/k."""
        check_range("rail_wavelength", rail_wavelength, 0.0, lo_open=True, unit="m")
        check_range("base_wavelength", base_wavelength, 0.0, lo_open=True, unit="m")
        check_range("slab_elastic_modes", slab_elastic_modes, 0)
        L = track.length
        return cls(rail=int(np.floor(2 * L / rail_wavelength + 1e-9)),
                   slab=2 + int(slab_elastic_modes),
                   base=int(np.floor(2 * L / base_wavelength + 1e-9)))


@functools.lru_cache(maxsize=16)
def free_free_roots(n: int) -> np.ndarray:
    """The first ``n`` roots b of cos(b) cosh(b) = 1 (b = beta * l): 4.7300, 7.8532, 10.9956, ..."""
    roots = []
    for k in range(1, n + 1):
        b = (k + 0.5) * np.pi
        for _ in range(50):  # Newton on cos(b) - 1/cosh(b), which is well scaled
            f = np.cos(b) - 1.0 / np.cosh(b)
            df = -np.sin(b) + np.tanh(b) / np.cosh(b)
            step = f / df
            b -= step
            if abs(step) < 1e-15 * b:
                break
        roots.append(b)
    out = np.array(roots)
    out.flags.writeable = False
    return out


def free_free_shapes(xi: np.ndarray, length: float, n_elastic: int) -> np.ndarray:
    """Free-free beam modes at ``xi`` in [0, length], normalised to mean square 1.

    Columns: rigid translation, rigid rotation, then the elastic modes
    ``cosh + cos - G (sinh + sin)``, evaluated in a form that does not subtract
    cosh-sized numbers (``cosh y - G sinh y`` is rewritten with ``1 - G``
    computed directly), so high modes keep full precision.
    """
    xi = np.asarray(xi, float)
    u = xi / length
    cols = [np.ones_like(u), np.sqrt(12.0) * (u - 0.5)]
    for b in free_free_roots(n_elastic):
        y = b * u
        denom = np.sinh(b) - np.sin(b)
        one_minus_G = (np.cos(b) - np.sin(b) - np.exp(-b)) / denom
        G = 1.0 - one_minus_G
        # cosh y - G sinh y = (e^y (1 - G) + e^-y (1 + G)) / 2
        hyper = 0.5 * (np.exp(y) * one_minus_G + np.exp(-y) * (1.0 + G))
        cols.append(hyper + np.cos(y) - G * np.sin(y))
    return np.stack(cols, axis=-1)


def sine_shapes(x, length, n):
    """sqrt(2) sin(k pi x / L), k = 1..n: unit mean square over the span."""
    k = jnp.arange(1, n + 1)
    return jnp.sqrt(2.0) * jnp.sin(jnp.pi * k * jnp.asarray(x)[..., None] / length)
