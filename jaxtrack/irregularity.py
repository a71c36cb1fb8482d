"""Random vertical track irregularity from the Chinese high-speed PSD (paper Eq. 20)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._pytree import check_range, pytree_dataclass, static
from ._types import ArrayLike, KeyLike, Profile, RealArrayLike

__all__ = ["Irregularity", "IrregularitySum", "chinese_hsr_psd", "sample_irregularity"]

# Vertical profile of ballastless track, Chinese high-speed average PSD
# (Zhai et al. 2015, as cited by the paper): S(f) = A / f^n, mm^2/(1/m), f in 1/m.
_BREAKS = np.array([0.0187, 0.0474, 0.1533])
_A = np.array([1.0544e-5, 3.5588e-3, 1.9784e-2, 3.9488e-4])
_N = np.array([3.3891, 1.9271, 1.3643, 3.4516])


def chinese_hsr_psd(f: RealArrayLike) -> np.ndarray:
    """PSD (mm^2 per 1/m) at spatial frequency ``f`` (1/m)."""
    f = np.asarray(f, float)
    seg = np.searchsorted(_BREAKS, f)
    return _A[seg] / f ** _N[seg]


@pytree_dataclass
class Irregularity:
    """A profile (m, positive downward = a dip in the rail) on a uniform grid."""

    values: Float[Array, " n"]
    """m at x0 + k dx."""
    x0: float = static(0.0)
    """m, the first sample's position."""
    dx: float = static(0.025)
    """m, the sample spacing."""

    def __call__(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        grid = self.x0 + self.dx * jnp.arange(jnp.shape(self.values)[-1])
        return jnp.interp(x, grid, self.values)


@pytree_dataclass
class IrregularitySum:
    """The sum of several rail profiles (callables x -> z, m): for instance a random
    irregularity and a settlement applied to the rail (``Scenario.perfect_contact``)."""

    parts: tuple[Profile, ...]
    """The profiles summed."""

    def __call__(self, x: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        return sum(p(x) for p in self.parts)


def sample_irregularity(key: KeyLike, x_start: float, x_end: float, *, dx: float = 0.025,
                        wavelengths: tuple[float, float] = (2.0, 200.0),
                        n_freq: int = 1000) -> Irregularity:
    """One sample by spectral representation: sum of cosines with random phases.

    z(x) = sum_k sqrt(2 S(f_k) df) cos(2 pi f_k x + phi_k), f_k uniform over
    the wavelength band, phi_k ~ U(0, 2 pi) from ``key``.

    Args:
        key: a JAX PRNG key (draws the phases).
        x_start: m, the first sample's position.
        x_end: m, covered up to here (rounded up to whole ``dx``).
        dx: m, the sample spacing (at most a quarter of the shortest wavelength).
        wavelengths: m, the band ``(shortest, longest)`` of the PSD sampled.
        n_freq: cosines over the band.

    Returns:
        An ``Irregularity`` (m, positive downward) on the grid from ``x_start``.
    """
    lo, hi = wavelengths
    check_range("wavelengths[0]", lo, 0.0, lo_open=True, unit="m")
    check_range("wavelengths[1]", hi, lo, lo_open=True, unit="m")
    check_range("dx", dx, 0.0, 0.25 * lo, lo_open=True, unit="m")
    df = (1.0 / lo - 1.0 / hi) / n_freq
    f = 1.0 / hi + df * (np.arange(n_freq) + 0.5)
    amp = jnp.asarray(1e-3 * np.sqrt(2.0 * chinese_hsr_psd(f) * df))  # mm -> m
    phase = jax.random.uniform(key, (n_freq,), minval=0.0, maxval=2.0 * np.pi)
    x = x_start + dx * np.arange(int(np.ceil((x_end - x_start) / dx)) + 1)
    values = jnp.cos(2.0 * np.pi * jnp.asarray(x)[:, None] * f[None, :] + phase[None, :]) @ amp
    return Irregularity(values, x0=float(x_start), dx=float(dx))
