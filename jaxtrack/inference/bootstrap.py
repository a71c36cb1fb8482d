"""A linearised parametric bootstrap of a correlated-noise fit: the covariance of its
estimate from records simulated from the fitted model over fresh rails.

The generalised-least-squares covariance (``covariance.gauss_newton_covariance``) is that
of the linearised estimator under the noise model: the car-body response to the rail
irregularity of the *unsettled* track, stationary, plus white sensor noise. Near a
settlement the response to the same rail is not that: the model is not linear in the
rail and the settlement together (where the slab hangs or presses its mortar the track
answers the rail differently), and every pass over one rail repeats the difference, so it
does not average over passes. One pass hides it in its noise; at four passes over one rail
the GLS standard deviations of a 10 mm settlement come out 1.6 times too small
(``benchmarks/bench_passes.py``).

Each bootstrap draw is one rail (the Chinese PSD, Eq. 20, at the fit's irregularity level,
on the wavenumbers of ``passes``), under every pass. A pass's record over it is

    [y(settlement + rail) - y(rail)] + y_lin(rail) + sensor noise:

the full model's response to the rail at the fitted settlement less the unsettled
track's (both runs start from rest on the rail, a transient as large as the response
itself that cancels in the difference), which is the settlement's response as the rail
changes it, plus the unsettled track's stationary response to the same rail through the
noise model's transfer function (``passes.pass_rows``), plus white sensor noise at the
fit's level. On it the estimator takes one Gauss-Newton step from the fitted parameters
(the step a converged fit takes to first order), weighed as the fit weighs. The bootstrap covariance is those steps' covariance
over the draws; it holds the irregularity response near the settlement, the sensor noise
and their correlation over the passes, as the model has them. What it cannot hold is any
error of the model itself (its vehicle, track or contact law off the real ones).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..irregularity import Irregularity, IrregularitySum, chinese_hsr_psd
from ..settlement import UniformSettlement
from .covariance import inverse_information, weighing
from .experiment import passes_of, predict
from .noise import NoiseModel
from .passes import pass_rows, wavenumbers

__all__ = ["Bootstrap", "bootstrap", "DEFAULT_DRAWS"]

DEFAULT_DRAWS = 64  # rails: a standard deviation to +-9 % (1 / sqrt(2 x 64))
_RAIL_DX = 0.1  # m, the drawn rail's grid: 20 points on the band's shortest wave (2 m)
# rails run at once: the per-step work in larger array operations (a sweep's batch of 16
# runs at 0.37 of single calls' time per case on this 2-core machine, docs/benchmarks.md)
_BATCH = 16


@dataclasses.dataclass(frozen=True)
class Bootstrap:
    """A fit's bootstrap (module docstring), in the profile's parameters (SI)."""

    cov: np.ndarray
    """(k, k) the steps' covariance over the draws."""
    std: np.ndarray
    """(k,) its standard deviations."""
    steps: np.ndarray
    """(draws, k) each draw's Gauss-Newton step from the fitted parameters."""
    gls_std: np.ndarray
    """(k,) the linearised GLS standard deviations at the same point, for comparison."""


def bootstrap(exp, profile, params, noise, *, draws: int = DEFAULT_DRAWS,
              key=None) -> Bootstrap:
    """The bootstrap of a fit of ``profile`` at ``params`` to ``exp`` (an ``Experiment`` or
    several, passes of one line in one model coordinate) under ``noise`` (the fit's:
    ``FitResult.noise``, one ``NoiseModel`` over all passes or one per pass, at its
    estimated levels). ``key``: a JAX PRNG key for the rails and the sensor noise."""
    if not (isinstance(draws, (int, np.integer)) and draws >= 8):
        raise ValueError(f"draws must be a whole number >= 8 (rails); got {draws!r}")
    passes = list(passes_of(exp))
    models = tuple(noise) if isinstance(noise, (tuple, list)) else (noise,)
    if not all(isinstance(m, NoiseModel) for m in models):
        raise ValueError("noise: the bootstrap draws the rail at the fit's irregularity level; "
                         "it needs the correlated-noise fit's NoiseModel(s) (FitResult.noise), "
                         f"got {[type(m).__name__ for m in models]}")
    if len(models) not in (1, len(passes)):
        raise ValueError(f"noise: one model over all {len(passes)} passes or one per pass; got "
                         f"{len(models)}")
    key = jax.random.PRNGKey(0) if key is None else key
    p = jnp.asarray(params, float)
    settlement = profile.settlement(p)
    weigh = weighing(models)
    Js, base = [], []
    for e in passes:
        J, m = jax.jacfwd(lambda q, e=e: (e.predict(profile.settlement(q)),) * 2,
                          has_aux=True)(p)
        Js.append(np.asarray(J))
        base.append(np.asarray(m))
    Jw = weigh(Js)
    cov0 = inverse_information(Jw.T @ Jw)
    ends = [sorted(float(e.chainage(v)) for v in (e.track.x_start, e.track.x_end))
            for e in passes]  # each pass's track in the line's chainage
    lo, hi = min(a for a, _ in ends), max(b for _, b in ends)
    kappa, dk = wavenumbers()
    rows = [pass_rows(e, kappa, dk) for e in passes]  # the linear response, per coefficient
    x = lo + _RAIL_DX * np.arange(int(math.ceil((hi - lo) / _RAIL_DX)) + 1)
    theta = 2.0 * np.pi * kappa[:, None] * x[None, :]
    amp = np.sqrt(1e-6 * chinese_hsr_psd(kappa) * dk)[:, None]  # mm^2 m -> m^2 m
    cos, sin = amp * np.cos(theta), amp * np.sin(theta)
    del theta
    level = [(models[0] if len(models) == 1 else models[k]) for k in range(len(passes))]
    flat = UniformSettlement(0.0)
    layouts = [e.as_pass() for e in passes]
    keys = [jax.random.split(jax.random.fold_in(key, d)) for d in range(draws)]
    a, b = np.moveaxis(np.array([np.asarray(jax.random.normal(k_rail, (2, kappa.size)))
                                 for k_rail, _ in keys]), 1, 0)  # (draws, n_kappa) each
    rails = a @ cos + b @ sin  # Re sum sqrt(S dkappa) (a - ib) exp(2 pi i kappa x), per draw
    residuals = []
    for j, (e, pd, F, m, nm) in enumerate(zip(passes, layouts, rows, base, level)):
        root = math.sqrt(max(nm.irregularity_scale, 0.0))
        # the rail's response at the fitted settlement less the unsettled track's, both
        # started from rest on it (their start transients cancel): what the settlement
        # changes in the response; and the unsettled track's stationary response, linear
        # (a mirrored pass reads the rail backwards, from the grid's far end)
        seen, x0 = ((rails, lo) if e.mirror is None
                    else (rails[:, ::-1], float(e.chainage(x[-1]))))
        settled = (_batched(pd, root * seen, settlement, x0)
                   - _batched(pd, root * seen, flat, x0))
        linear = root * (a @ F.real.T + b @ F.imag.T)
        sensor = nm.sensor_std * np.array([np.asarray(jax.random.normal(
            jax.random.fold_in(k_sensor, j), m.shape)) for _, k_sensor in keys])
        residuals.append((m[None, :] - (settled + linear + sensor)).T)  # (values, draws)
    steps = (-cov0 @ (Jw.T @ weigh(residuals))).T
    cov = np.cov(steps, rowvar=False)
    return Bootstrap(cov, np.sqrt(np.diag(cov)), steps, np.sqrt(np.diag(cov0)))


def _batched(d, rails, settlement, x0) -> np.ndarray:
    """(draws, values): the pass's model records over ``rails`` (draws, grid), ``_BATCH`` at
    a time (the last batch padded, so every batch runs one program)."""
    out = []
    for k in range(0, rails.shape[0], _BATCH):
        chunk = rails[k:k + _BATCH]
        pad = np.concatenate([chunk, np.repeat(chunk[-1:], _BATCH - chunk.shape[0], axis=0)])
        out.append(np.asarray(_runs(d, jnp.asarray(pad), settlement, x0=x0))[:chunk.shape[0]])
    return np.concatenate(out)


@functools.partial(jax.jit, static_argnames=("x0",))
def _runs(d, values, settlement, x0):
    """The pass's model records over a batch of rails on the bootstrap's grid from ``x0``
    (on the rail it knows, where it knows one): one program per pass layout."""
    def run(v):
        rail = Irregularity(v, x0=x0, dx=_RAIL_DX)
        if d.irregularity is not None:
            rail = IrregularitySum((d.irregularity, rail))
        return predict(dataclasses.replace(d, irregularity=rail), settlement)

    return jax.vmap(run)(values)
