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
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._pytree import check_range, pytree_dataclass, static

if TYPE_CHECKING:
    from .track import AbstractTrack

__all__ = ["ModeCounts", "MirroredSines", "free_free_roots", "free_free_shapes", "sine_shift", "DEFAULT_RAIL_WAVELENGTH",
           "DEFAULT_BASE_WAVELENGTH", "DEFAULT_SLAB_ELASTIC_MODES"]

# Shortest modal wavelength kept in the rail: twice the fastener spacing, so the
# rail can bend between fasteners (Zhai's usual choice: modes up to the number
# of sleeper/fastener bays). Convergence study: docs/model.md and tests/test_dynamics.py.
DEFAULT_RAIL_WAVELENGTH = 1.25  # m
# The base is 17x stiffer than the rail and carries no point load; bending
# shorter than a few metres is not excited.
DEFAULT_BASE_WAVELENGTH = 2.5  # m
# Elastic free-free modes per slab (first at 30 Hz, sixth at 560 Hz).
DEFAULT_SLAB_ELASTIC_MODES = 6


@pytree_dataclass
class ModeCounts:
    """How many modes the modal track keeps per layer (the Ritz bases of paper Eq. 13).

    Counts are static: another count is another compiled program. The field defaults
    are the paper track's (150 m: ``ModeCounts.for_track(Track())``); a track's own
    default is ``Track.default_modes()``, from the shortest wavelengths kept
    (``DEFAULT_RAIL_WAVELENGTH``, ``DEFAULT_BASE_WAVELENGTH``,
    ``DEFAULT_SLAB_ELASTIC_MODES``).
    """

    rail: int = static(240)
    """Sine modes of the rail (a simply supported beam over the track)."""
    slab: int = static(2 + DEFAULT_SLAB_ELASTIC_MODES)
    """Free-free modes of each slab, including the 2 rigid-body modes."""
    base: int = static(120)
    """Sine modes of the concrete base (a simply supported beam over the track)."""

    def __post_init__(self):
        check_range("ModeCounts.rail", self.rail, 1)
        check_range("ModeCounts.slab", self.slab, 2)
        check_range("ModeCounts.base", self.base, 1)

    @classmethod
    def for_track(cls, track: AbstractTrack, rail_wavelength: float = DEFAULT_RAIL_WAVELENGTH,
                  base_wavelength: float = DEFAULT_BASE_WAVELENGTH,
                  slab_elastic_modes: int = DEFAULT_SLAB_ELASTIC_MODES) -> ModeCounts:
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
    return jnp.sqrt(2.0) * _sin_multiples(jnp.pi * jnp.asarray(x) / length, n)


def _sin_multiples(theta, n):
    """(..., n) sin(k theta), k = 1..n, from about 4 sqrt(n) sines and cosines.

    With k = a b_count + b: sin(k t) = sin(a b_count t) cos(b t) + cos(a b_count t) sin(b t).
    Inside the time loop this replaces 4 x 240 sines per step by 4 x 64 and an
    outer product (bench_dynamics.py --kernels: 2.5 against 6.8 us); the error
    is that of the direct form, a few ulp of the angle.
    """
    b_count = int(np.ceil(np.sqrt(n + 1)))
    a_count = -(-(n + 1) // b_count)
    theta = jnp.asarray(theta)[..., None]
    coarse = theta * (b_count * np.arange(a_count))
    fine = theta * np.arange(b_count)
    # the sum of two outer products as one (a, 2) @ (2, b) product: written
    # elementwise, XLA fuses the sines into it and evaluates each one again for
    # every element that uses it (3.5x slower than the direct sines)
    left = jnp.stack([jnp.sin(coarse), jnp.cos(coarse)], axis=-1)
    right = jnp.stack([jnp.cos(fine), jnp.sin(fine)], axis=-2)
    grid = left @ right
    return grid.reshape(grid.shape[:-2] + (a_count * b_count,))[..., 1:n + 1]


class MirroredSines(NamedTuple):
    """Sine modes sin(k pi s / L), k = 1..n, on points placed symmetrically about mid-span.

    Mirrored about mid-span, odd-k sines are even and even-k sines are odd, so
    the (n, P) shape matrix is two (n/2, P/2) blocks: every product with it
    reads half the numbers. Inside the time loop the four products with the
    rail and base shapes are most of a step; in halves the default step took
    22 instead of 32 us (bench_dynamics.py --kernels: 7.4 against 9.9 us for
    the rail's two products alone). ``halves``
    holds the odd-k and the even-k rows at the first ``ceil(P/2)`` points (a
    zero row pads an odd ``n``).

    Both products read the one stored ``halves``: the synthesis contracts its
    mode axis (stacked displacement and velocity rows, YNNPACK), the projection
    its point axis (one row: XLA's own matrix-vector product, reading the matrix
    as stored). A transposed copy for the projection doubled the memory a step
    reads: the rail's and the base's matrices, 460 kB, no longer stayed in a
    core's 1 MB L2 cache, and the default step was 9 % slower.
    """

    halves: np.ndarray  # (2, ceil(n / 2), ceil(P / 2))
    n_modes: int
    n_points: int

    @classmethod
    def at(cls, s, length, n):
        """``sqrt(2) sin(k pi s / L)`` at ``s`` (m from the left support, increasing)."""
        s = np.asarray(s, float)
        if not np.allclose(s + s[::-1], length, rtol=0.0, atol=1e-9 * length):
            raise ValueError("MirroredSines: the points must be symmetric about mid-span")
        full = np.sqrt(2.0) * np.sin(np.pi * np.arange(1, n + 1)[:, None] * s[None, :] / length)
        full = np.pad(full, ((0, n % 2), (0, 0)))
        h = -(-s.size // 2)
        halves = np.ascontiguousarray(np.stack([full[0::2, :h], full[1::2, :h]]))
        halves.flags.writeable = False
        return cls(halves, int(n), int(s.size))

    def dense(self):
        """(n, P) the full shape matrix (numpy; for what runs outside the time loop)."""
        odd, even = self.halves
        h, m = self.halves.shape[2], self.n_points // 2
        rows = np.empty((2 * odd.shape[0], self.n_points))
        rows[0::2, :h], rows[1::2, :h] = odd, even
        rows[0::2, h:] = odd[:, :m][:, ::-1]
        rows[1::2, h:] = -even[:, :m][:, ::-1]
        return rows[:self.n_modes]

    def synthesise(self, halves, q):
        """(..., P) values at the points of modal amplitudes ``q`` (..., n);
        ``halves`` is ``self.halves``, scaled (traced)."""
        q = jnp.asarray(q)
        lead = q.shape[:-1]
        q = jnp.concatenate([q, jnp.zeros(lead + (self.n_modes % 2,), q.dtype)], axis=-1)
        parity = jnp.moveaxis(q.reshape(lead + (-1, 2)), -1, 0)  # (2, ..., n/2)
        odd, even = _halves_product(parity, halves)
        mirrored = (odd - even)[..., :self.n_points // 2]
        return jnp.concatenate([odd + even, mirrored[..., ::-1]], axis=-1)

    def project(self, halves, f):
        """(..., n) modal loads of point loads ``f`` (..., P): the transposed product;
        ``halves`` is ``self.halves``, scaled (traced)."""
        f = jnp.asarray(f)
        h, m = halves.shape[2], self.n_points // 2
        near = f[..., :h]
        far = f[..., ::-1][..., :m]
        far = jnp.concatenate([far, jnp.zeros(f.shape[:-1] + (h - m,), f.dtype)], axis=-1)
        parity = jnp.stack([near + far, near - far])  # (2, ..., h)
        # (2, ..., n/2), then the odd and even modes interleaved (elementwise)
        loads = jnp.moveaxis(jnp.einsum("p...h,pmh->p...m", parity, halves), 0, -1)
        return loads.reshape(loads.shape[:-2] + (-1,))[..., :self.n_modes]


_ROWS_APART = 4  # the step synthesises 2 (displacement, velocity)


@jax.custom_jvp
def _halves_product(parity, halves):
    """(2, ..., h) = (2, ..., n/2) x (2, n/2, h): the synthesis's product.

    Its own JVP only so that reverse mode reads ``halves`` as stored. Stacked
    rows (displacement and velocity) make the product one matrix product; its
    transpose contracts the matrix's minor axis with several rows, which
    YNNPACK does by repacking the matrix on every step (the base's was the
    largest kernel of a backward step in a profile, the rail's the next). The
    tangent is taken a row at a time instead, so that its transpose is one-row
    products, which XLA's matrix-vector kernel does reading the matrix as
    stored: the gradient benchmark's ``grad`` 11 % faster (in-process A/B);
    forward mode (``jacfwd``) and the plain call unchanged. Beyond
    ``_ROWS_APART`` rows the tangent is the one product again (a loop of many
    small products would only lengthen the program).
    """
    return _product(parity, halves)


def _product(parity, halves):
    return jnp.einsum("p...m,pmh->p...h", parity, halves)


def _halves_product_jvp(primals, tangents):
    parity, halves = primals
    d_parity, d_halves = tangents
    terms = []
    if not isinstance(d_parity, jax.custom_derivatives.SymbolicZero):
        rows = d_parity.reshape((2, -1, parity.shape[-1]))
        if rows.shape[1] > _ROWS_APART:
            terms.append(_product(d_parity, halves))
        else:
            terms.append(jnp.stack([_product(rows[:, r], halves) for r in range(rows.shape[1])],
                                   axis=1).reshape(d_parity.shape[:-1] + halves.shape[-1:]))
    # the matrix's own tangent (its mass normalisation, when a mass is differentiated);
    # a symbolic zero otherwise, so that no product with zeros runs in every step
    if not isinstance(d_halves, jax.custom_derivatives.SymbolicZero):
        terms.append(_product(parity, d_halves))
    out = _product(parity, halves)
    if not terms:
        return out, jnp.zeros_like(out)
    return out, terms[0] if len(terms) == 1 else terms[0] + terms[1]


_halves_product.defjvp(_halves_product_jvp, symbolic_zeros=True)


@functools.lru_cache(maxsize=32)
def sine_shift(n, length, d):
    """(n, n) ``P_jk = (2/L) int_0^{L-d} sin(j pi s/L) sin(k pi (s+d)/L) ds``: sine modes of
    a span moved by ``d`` onto those of the span, the stretch that left it dropped."""
    if d == 0.0:
        return np.eye(n)
    j = np.arange(1, n + 1)[:, None]
    k = np.arange(1, n + 1)[None, :]
    ell, beta = length - d, k * np.pi * d / length

    def cos_integral(alpha, phase):  # int_0^ell cos(alpha s + phase) ds
        safe = np.where(alpha == 0.0, 1.0, alpha)
        return np.where(alpha == 0.0, ell * np.cos(phase),
                        (np.sin(alpha * ell + phase) - np.sin(phase)) / safe)

    w = np.pi / length
    out = (cos_integral((j - k) * w, -beta) - cos_integral((j + k) * w, beta)) / length
    out.flags.writeable = False
    return out
