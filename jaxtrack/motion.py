"""The train's motion along the line, estimated from measured positions over the whole record.

Positions off a train (GNSS, an odometer, or either interpolated to the accelerometer's
samples) are measurements with errors of tenths of a metre, not the motion itself. The
motion is a cubic spline in time (uniform knots every ``DEFAULT_KNOT_SPACING`` s, a
B-spline basis) fitted to all the record's positions at once by weighted least squares,
with a loose prior on the jerk of each knot span (``DEFAULT_JERK_SCALE``) that decides
only where the positions say nothing (a dropout); a penalised spline, P-spline in Eilers
and Marx's terms (Statistical Science 11(2), 1996). From it come the positions, speeds and
accelerations that the windows, templates and fits use, and the standard deviation of the
smoothed position at any time, which a settlement's centre inherits.

The positions' error is the one stated (``error``, m) or, when none is stated, estimated
from the residuals (1.4826 x their median absolute deviation, which one jump does not
move). Positions interpolated from a slower log are correlated from sample to sample:
the covariance is scaled by the residuals' integrated autocorrelation (their effective
number of independent samples), so the stated uncertainty does not shrink with the
interpolation. A position more than ``MAX_POSITION_SIGMAS`` errors from the motion (an
odometer reset, a missed pulse) and a motion whose speed is not positive (running
backwards) are refused, naming the row.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from jaxtyping import Float

from ._types import RealArrayLike

__all__ = ["Motion", "smooth_motion", "DEFAULT_KNOT_SPACING", "DEFAULT_JERK_SCALE",
           "MAX_POSITION_SIGMAS", "MIN_POSITION_ERROR"]

# s between knots. Within a span the spline is a cubic (constant jerk); a train's jerk
# changes when the driver or the brake controller changes the effort, a few times a
# minute, and a jerk change of 0.5 m/s^3 inside a 2 s span leaves ~2 cm that a cubic
# cannot follow, a tenth of a settlement centre's tolerance. 10 Hz GNSS puts 20
# positions in a span. Assumed; not from the paper.
DEFAULT_KNOT_SPACING = 2.0
# m/s^3, the prior standard deviation of each span's jerk. A train's jerk is near zero
# most of the time and up to ~0.5 m/s^3 while its effort changes; 10 Hz positions 0.4 m
# off fix a span's jerk to ~0.07 m/s^3, which this prior shrinks by a tenth, while it
# bridges a 20 s dropout within ~5 m (1 sigma; measured in tests/test_motion.py, where 2.0
# let the motion swing 18 m off in the gap and 0.1 shrinks a real jerk by a third).
# Assumed; not from the paper.
DEFAULT_JERK_SCALE = 0.2
# m: no position off a train is known better (RTK GNSS: a centimetre or two); the floor of
# an error estimated from positions that a model made exactly
MIN_POSITION_ERROR = 0.01
# a residual beyond this many position errors is not noise (a probability of 2e-9 per
# Gaussian sample: none in a day of 10 Hz positions) but a jump, and is refused
MAX_POSITION_SIGMAS = 6.0


def _cardinal(u, derivative=0):
    """The uniform cubic B-spline on [0, 4] (and its derivatives) at ``u``; 0 outside."""
    u = np.asarray(u, float)
    out = np.zeros_like(u)
    pieces = (
        (lambda s: s**3 / 6, lambda s: s**2 / 2, lambda s: s),
        (lambda s: (-3 * s**3 + 12 * s**2 - 12 * s + 4) / 6,
         lambda s: (-9 * s**2 + 24 * s - 12) / 6, lambda s: -3 * s + 4),
        (lambda s: (3 * s**3 - 24 * s**2 + 60 * s - 44) / 6,
         lambda s: (9 * s**2 - 48 * s + 60) / 6, lambda s: 3 * s - 8),
        (lambda s: (4 - s) ** 3 / 6, lambda s: -((4 - s) ** 2) / 2, lambda s: 4 - s),
    )
    for k, piece in enumerate(pieces):
        inside = (u >= k) & (u < k + 1)
        out[inside] = piece[derivative](u[inside])
    return out


@dataclasses.dataclass(frozen=True)
class Motion:
    """A smoothed motion: the leading wheelset's position (m) as a cubic spline in time (s).

    ``coef`` are the B-spline coefficients (m) on knots ``t0 + (j - 3) spacing``,
    ``cov`` their covariance (m^2), ``error`` the positions' error it assumed (m, stated
    or estimated) and ``correlation`` the residuals' integrated autocorrelation (1 for
    independent positions), by which ``cov`` is scaled.
    """

    t0: float
    spacing: float
    coef: Float[np.ndarray, " m"]
    cov: Float[np.ndarray, "m m"]
    error: float
    correlation: float

    def basis(self, t: RealArrayLike, derivative: int = 0) -> np.ndarray:
        """(..., m) the basis functions (or their ``derivative``-th time derivative) at ``t``."""
        u = (np.asarray(t, float)[..., None] - self.t0) / self.spacing
        j = np.arange(self.coef.size)
        return _cardinal(u - j + 3.0, derivative) / self.spacing**derivative

    def position(self, t: RealArrayLike) -> np.ndarray:
        """m, the smoothed position at times ``t`` (s)."""
        return self.basis(t) @ self.coef

    def speed(self, t: RealArrayLike) -> np.ndarray:
        """m/s."""
        return self.basis(t, 1) @ self.coef

    def acceleration(self, t: RealArrayLike) -> np.ndarray:
        """m/s^2."""
        return self.basis(t, 2) @ self.coef

    def shifted(self, dx: float) -> Motion:
        """The same motion ``dx`` m further along (B-splines sum to one)."""
        return dataclasses.replace(self, coef=self.coef + dx)

    def in_chainage(self, offset: float, scale: float) -> Motion:
        """The motion of the positions ``offset + scale x`` (m): a linear map of the spline
        (``scale`` < 0 mirrors it)."""
        return dataclasses.replace(self, coef=offset + scale * self.coef,
                                   cov=scale**2 * self.cov, error=abs(scale) * self.error)

    def position_std(self, t: RealArrayLike) -> np.ndarray:
        """m, the smoothed position's standard deviation at ``t`` (s)."""
        b = self.basis(t)
        return np.sqrt(np.maximum(np.einsum("...i,ij,...j->...", b, self.cov, b), 0.0))


def smooth_motion(t: RealArrayLike, x: RealArrayLike, *, error: float | None = None,
                  spacing: float = DEFAULT_KNOT_SPACING, jerk: float = DEFAULT_JERK_SCALE,
                  unstated_limit: float = math.inf, source: str = "record",
                  first_row: int = 2) -> Motion:
    """The smooth motion through positions ``x`` (m) measured at times ``t`` (s).

    Args:
        t: s, increasing.
        x: m, the leading wheelset's measured positions.
        error: m, the positions' standard error (None: estimated from the residuals).
        spacing: s between the spline's knots.
        jerk: m/s^3, the prior standard deviation of each span's jerk.
        unstated_limit: m; with no stated ``error``, a position this far from the motion is
            refused too, whatever the scatter of the others.
        source: names the record in errors.
        first_row: the file row of the first position, for errors (2: after a header).

    Returns:
        A ``Motion``. Refused (``ValueError`` naming the row): a position more than
        ``MAX_POSITION_SIGMAS`` errors from the smoothed motion, and a smoothed speed
        that is not positive.
    """
    t, x = np.asarray(t, float), np.asarray(x, float)
    if error is not None and not (math.isfinite(error) and error > 0.0):
        raise ValueError(f"the position error must lie in (0, inf) m; got {error!r}")
    for name, value in (("knot spacing", spacing), ("jerk scale", jerk)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"the motion's {name} must lie in (0, inf); got {value!r}")
    t0 = float(t[0])
    spans = max(1, math.ceil((float(t[-1]) - t0) / spacing - 1e-9))
    empty = Motion(t0, float(spacing), np.zeros(spans + 3), np.zeros((spans + 3,) * 2), 1.0, 1.0)
    B = empty.basis(t)
    # each span's jerk is a third difference of the coefficients over spacing^3
    D = np.diff(np.eye(spans + 3), 3, axis=0) / spacing**3 / jerk

    def solve(sigma):
        A = np.concatenate([B / sigma, D])
        rhs = np.concatenate([x / sigma, np.zeros(D.shape[0])])
        # about the first position: the coefficients are O(km), their differences O(m)
        coef = np.linalg.lstsq(A, rhs - A @ np.full(spans + 3, x[0]), rcond=None)[0] + x[0]
        return coef, np.linalg.inv(A.T @ A)

    # unstated: first as if the positions were near exact (the prior then only bridges what
    # they leave open), which gives their scatter
    sigma = 1e-6 if error is None else float(error)
    coef, cov = solve(sigma)
    r = x - B @ coef
    limit = MAX_POSITION_SIGMAS * sigma
    if error is None:
        # robust: a jump does not inflate the error it is measured against; weighted by the
        # scatter itself (positions a model made exactly keep their motion exactly), judged
        # and given an uncertainty by no less than MIN_POSITION_ERROR
        scatter = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        weight = max(scatter, 1e-9 * max(1.0, float(np.ptp(x))))
        coef, cov = solve(weight)
        sigma = max(scatter, MIN_POSITION_ERROR)
        if sigma != weight:
            cov = solve(sigma)[1]
        r = x - B @ coef
        limit = min(MAX_POSITION_SIGMAS * sigma, unstated_limit)
    worst = int(np.argmax(np.abs(r)))
    if abs(r[worst]) > limit:
        why = (f"{abs(r[worst]) / sigma:.1f} times the stated position error ({sigma:.3g} m); "
               f"at most {MAX_POSITION_SIGMAS:g}" if error is not None else
               f"more than {limit:.3g} m with no position error stated (the others scatter "
               f"{sigma:.3g} m or less: state the positions' error, position_error_m, if they "
               "are that uncertain)")
        raise ValueError(
            f"{source}: position_m at row {worst + first_row} ({float(x[worst])!r} m) lies "
            f"{r[worst]:+.3g} m from the smoothed motion, {why}: a jump (an odometer reset, a "
            "missed pulse) or a speed that changes faster than the motion follows; cut the "
            "record there or correct the position")
    v = empty.basis(t, 1) @ coef
    if np.min(v) <= 0.0:
        row = int(np.argmin(v))
        raise ValueError(f"{source}: position_m must run one way through the record (the "
                         f"train may not stop or reverse in it); the smoothed speed is "
                         f"{v[row]:.3g} m/s at row {row + first_row}")
    tau = _integrated_autocorrelation(r)
    return Motion(t0, float(spacing), coef, tau * cov, sigma, tau)


def _integrated_autocorrelation(r):
    """1 + 2 x the sum of the residuals' autocorrelations, summed over Geyer's initial
    positive sequence (Statistical Science 7(4), 1992): how many samples count as one."""
    r = r - r.mean()
    n = r.size
    f = np.fft.rfft(r, 2 * n)
    acf = np.fft.irfft(f * np.conj(f), 2 * n)[:n]
    if acf[0] <= 0.0:
        return 1.0
    rho = acf / acf[0]
    pairs = rho[0:n - 1:2] + rho[1:n:2]  # rho_2k + rho_2k+1, k = 0, 1, ...
    stop = np.flatnonzero(pairs <= 0.0)
    k = int(stop[0]) if stop.size else pairs.size
    return max(1.0, -1.0 + 2.0 * float(np.sum(pairs[:k])))
