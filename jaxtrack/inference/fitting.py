"""Fit a settlement profile to a measured car-body acceleration record.

``Experiment`` is the forward model on the record's time grid: settlement in,
car-body acceleration at the measured times out (optionally band-passed). The
loss is ``mean(r^2) / mean(a_meas^2) + penalty``, r the residual: dimensionless,
1 for a model that predicts nothing. ``fit`` minimises it over a profile's
unconstrained parameters (``jaxtrack.inference.profiles``): a coarse grid of starts in one
``vmap`` batch (at the coarse resolution preset), then from the best start
Levenberg-Marquardt on the residual (forward-mode Jacobians, one compiled
program per layout) until the Gauss-Newton model predicts no further decrease;
or, with ``method="lbfgs"``, Adam then L-BFGS with a zoom line search (optax).

Noise: by default (``noise="correlated"``) the residual is modelled as the
car-body response to random track irregularity plus white sensor noise
(``jaxtrack.inference.noise``): after the least-squares fit above, the two noise levels
are estimated from its residual by maximum likelihood, and the fit is refined
by generalised least squares (Levenberg-Marquardt on the whitened residual),
re-estimating the levels once more. The uncertainty is the Gauss-Newton
covariance of that generalised least squares problem. ``noise="white"`` stops
after the first stage and scales the ordinary Gauss-Newton covariance by the
residual variance, which understates the error whenever the record holds
irregularity. Several records of one section are passes over one irregularity, compared
under one likelihood (``jaxtrack.inference.passes``); ``noise="independent"`` gives each
its own.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from .._pytree import check_range
from .bias import estimate as estimate_bias
from .bias import estimate_passes, project
from .covariance import (
    covariance_from,
    gauss_newton_covariance,
    inverse_information,
    prior_weight,
    weighing,
    white_weight,
    whitener,
)
from .experiment import Experiment, passes_of, predict, stack
from .solvers import lbfgs_minimise, lm_minimise, objectives, profile_arg, unwrap_profile

if TYPE_CHECKING:
    from .._types import RealArrayLike
    from .noise import NoiseModel
    from .profiles import AbstractProfile

__all__ = ["FitResult", "fit", "NOISE_MODELS"]

DEFAULT_MAX_ITER = 100  # LM steps (or L-BFGS iterations) at most
DEFAULT_ADAM_STEPS = 15  # Adam warm-up steps before L-BFGS
# "correlated": one irregularity under every pass (passes.shared_noise_model); "independent":
# each pass's own, which overstates what repeated passes of one line tell
NOISE_MODELS = ("correlated", "independent", "white")
# Marquardt damping (relative to the diagonal of J^T J) of the first least-squares step.
# A multi-start point is a poor approximation; from the paper's example's best start the
# undamped Gauss-Newton step overshoots (amplitude 12 -> 5 mm, loss 0.09 -> 0.28), and
# 1e-3, x4 per rejection, took four Jacobians to reach a damping that lowers the loss
# (0.06). The GLS rounds start at the least-squares optimum, with 1e-3.
START_DAMPING = 0.1
DEFAULT_GLS_ROUNDS = 2  # noise-level estimates, each followed by a GLS refinement
DEFAULT_LM_STEPS = 8  # Levenberg-Marquardt steps per refinement (Gauss-Newton converges in 3-5)


@jax.jit
def _grid_losses(P, passes, profile):
    """Losses (n,) of the multi-start points ``P`` (n, n_params), one vmap batch, each at
    its best settlement scale, those scales (n,), and the losses at ``P`` as given (n,).

    The response is close to linear in the settlement's size, so each start is
    also judged at the scale c that minimises the loss of c x its prediction
    (closed form: the loss is quadratic in c when the penalty is), within
    ``_SCALES``. A start thus stands for every amplitude of its shape, and one
    amplitude per shape ranks the shapes as well as several. Profiles without
    ``scaled`` are judged as given (c = 1).
    """
    profile = unwrap_profile(profile)
    can_scale = hasattr(profile, "scaled")

    # in the complement of each pass's bias terms (the projection is symmetric and
    # idempotent, so m' P y and m' P m take it once)
    measured = [project(d.bias_basis, d.measured) for d in passes]

    def one(p):
        s = profile.settlement(p)
        w = [1.0 / (len(passes) * d.measured.size * d.power) for d in passes]
        m = [project(d.bias_basis, predict(d, s)) for d in passes]
        a = sum(wi * mi @ y for wi, mi, y in zip(w, m, measured))
        b = sum(wi * mi @ mi for wi, mi in zip(w, m)) + profile.penalty(p)
        yy = sum(wi * y @ y for wi, y in zip(w, measured))
        c = jnp.clip(a / b, *_SCALES) if can_scale else jnp.ones_like(a)
        return yy - 2.0 * c * a + c**2 * b, c, yy - 2.0 * a + b

    return jax.vmap(one)(P)


def _scaled_starts(P, passes, profile, key):
    """The multi-start points ``P`` each at its best scale (``_grid_losses``) and their
    losses there, evaluated exactly.

    The scale is judged as if the response were linear in the settlement's size; several
    times the grid's amplitude it is not (a short wave at the coarse preset was judged
    best at 5.5 times, where its true loss was 17 times the judged one, and the fit from it
    ran to a 0.58 m "settlement" that unloads the wheels). A second batch of the same
    shape, the same compiled program, evaluates every scaled start as it is."""
    loss, scale, _ = (np.asarray(v) for v in _grid_losses(jnp.asarray(P), passes,
                                                         profile=key))
    if not hasattr(profile, "scaled"):
        return P, loss
    S = np.stack([np.asarray(profile.scaled(p, c)) for p, c in zip(P, scale)])
    _, _, exact = _grid_losses(jnp.asarray(S), passes, profile=key)
    return S, np.asarray(exact)


_SCALES = (0.1, 10.0)  # the multi-start's settlement scales: a tenth to ten times the grid's


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The optimum and how it was reached. ``params``, ``std``, ``cov`` in SI."""

    profile: AbstractProfile
    """The profile fitted."""
    params: Float[np.ndarray, " n_params"]
    """SI (the profile's physical parameters)."""
    std: Float[np.ndarray, " n_params"]
    """Their standard deviations."""
    cov: Float[np.ndarray, "n_params n_params"]
    """Their covariance."""
    loss: float
    """Data term + penalty, at the optimum."""
    data_loss: float
    """mean(r^2) / mean(a_meas^2)."""
    residual_rms: float
    """m/s^2, the RMS of the residual at the optimum."""
    iterations: int
    """Optimiser steps (LM, or Adam + L-BFGS; plus the GLS's LM steps)."""
    converged: bool
    """The stopping rule was met (not max_iter)."""
    reason: str
    """Which rule stopped it."""
    start: Float[np.ndarray, " n_params"]
    """The chosen start (physical)."""
    grid: Float[np.ndarray, "n_starts n_params"]
    """Multi-start points."""
    grid_loss: Float[np.ndarray, " n_starts"]
    """Each start's loss at its best settlement scale (the start the fit takes is the
    lowest, so scaled)."""
    history: tuple
    """((iteration, phase, loss, max |grad|), ...) at the point each step left."""
    predicted: Float[np.ndarray, " n_samples"] | tuple
    """m/s^2 (several passes: one per pass)."""
    measured: Float[np.ndarray, " n_samples"] | tuple
    """m/s^2, as compared (band-passed)."""
    seconds: float
    """Wall time of the fit."""
    noise: NoiseModel | tuple | None = None
    """With its estimated levels (None: white)."""
    white: FitResult | None = None
    """The least-squares stage's result (correlated noise only)."""
    method: str = "lm"
    """The least-squares stage's optimiser."""
    bias: dict | tuple = dataclasses.field(default_factory=dict)
    """The accelerometer's bias at the optimum (``bias.estimate``: bias and drift with their
    standard deviations; empty where none is profiled out; a tuple of them, one per pass,
    for several)."""
    channel_std: Float[np.ndarray, "channels n_params"] | None = None
    """A several-channel record's: each channel's standard deviations alone (its own block of
    the noise model, its own bias terms, the same optimum, noise levels and passes), beside
    ``std``, all channels under one likelihood; None for one channel or white noise."""

    offsets: Float[np.ndarray, " passes_1"] | None = None
    """m, each pass after the first: added to its positions, they are the first pass's
    chainage (``fit(align=True)``); None: the passes taken as located."""
    offsets_std: Float[np.ndarray, " passes_1"] | None = None
    """m, their standard deviations."""

    @property
    def settlement(self):
        return self.profile.settlement(jnp.asarray(self.params))


def fit(exp: Experiment | Sequence[Experiment], profile: AbstractProfile, *,
        noise: str | NoiseModel | Sequence[NoiseModel] | None = "correlated",
        start: RealArrayLike | None = None, grid: RealArrayLike | None = None,
        method: str = "lm", screen: str | None = "coarse",
        adam_steps: int = DEFAULT_ADAM_STEPS, adam_lr: float = 0.05,
        max_iter: int = DEFAULT_MAX_ITER, gtol: float = 1e-6, ftol: float = 1e-5,
        patience: int = 3, gls_rounds: int = DEFAULT_GLS_ROUNDS,
        lm_steps: int = DEFAULT_LM_STEPS, max_rejections: int | None = None,
        gls_starts: Callable[[np.ndarray], RealArrayLike] | None = None,
        align: bool = False,
        progress: Callable[[str], object] | None = print) -> FitResult:
    """Fit ``profile``'s parameters to ``exp``'s record; see the module docstring.

    ``exp``: one ``Experiment``, or a sequence of them: several passes over the
    same section (different runs, speeds, vehicles), each with its own
    kinematics, fitted with one settlement. ``noise``: ``"correlated"`` (default; several
    passes under one likelihood over one irregularity, ``passes.shared_noise_model``),
    ``"independent"`` (each pass its own irregularity and levels: what passes over
    different rails would be), ``"white"``, or a ``noise.NoiseModel`` (of all passes
    together, or a sequence of one per pass; their levels are re-estimated).
    Least-squares stage: ``start`` (physical p) skips the multi-start grid;
    ``grid`` replaces the profile's default one. ``screen``: the resolution
    preset (``jaxtrack.resolution``) the grid and the ``gls_starts`` are evaluated
    at, when it is coarser than the passes' own (a start only has to land in the
    right basin: "coarse" is 2.5x cheaper and within ~2 % of "paper"); None evaluates at
    the passes' resolution. ``method``: ``"lm"`` (default) Levenberg-Marquardt
    on the residual, which converges in a few steps on a least-squares problem
    of a few parameters; ``"lbfgs"`` ``adam_steps`` Adam steps then L-BFGS with
    a zoom line search (optax), which needs one reverse-mode gradient rather
    than one forward-mode column per parameter and suits many parameters. It
    stops when the gradient's largest component (with respect to the
    unconstrained parameters) is below ``gtol``, or (LM) the Gauss-Newton
    model predicts a decrease below ``ftol`` relative, or the loss has changed by less
    than ``ftol`` (relative) ``patience`` iterations running (LM: while it predicts under
    half a unit of chi^2 left), or (LM,
    when ``max_rejections`` is given) after that many rejected steps running, which
    counts as converged when the remaining predicted decrease is under half a unit of
    chi^2 (the optimum known to within a standard deviation);
    ``converged`` is False when ``max_iter`` iterations pass first. The default
    ftol is a change of 1e-5 n in chi^2 = n loss / (residual variance / P):
    under 0.1 for records of up to 10 000 samples, far inside the noise.
    Correlated noise then runs ``gls_rounds`` rounds of (estimate the noise levels
    (each pass's, independent), at most ``lm_steps`` Levenberg-Marquardt steps on all passes'
    whitened residuals, stopped as above); ``converged`` is then the last
    round's (the least-squares stage's is ``white.converged``). ``gls_starts``: a
    function of the least-squares optimum (physical) giving other starts (k, n_params;
    physical) for the first GLS round: the GLS objective is evaluated at them and at the
    optimum in one vmapped batch (at ``screen``), and LM
    starts from the lowest (starts outside the profile's bounds are left out). The
    least-squares and GLS objectives weigh the record differently, and where the GLS one
    has several basins (a short settlement deeper than the slab can follow) the least-
    squares optimum can lie in the wrong one; ``scan`` passes amplitudes and centres
    around it (``CosineProfile.basin_starts``). With several passes, ``predicted`` and
    ``measured`` are tuples (one array per pass) and ``noise`` the model of all passes
    (or, independent, a tuple of one per pass).

    ``align``: several passes of a cosine profile under correlated noise: estimate each later
    pass's chainage offset with the settlement (``alignment.align``; ``offsets``,
    ``offsets_std``), its uncertainty in the parameters' covariance.

    ``adam_lr`` is the Adam stage's learning rate (on the unconstrained
    parameters); ``progress`` is called with a line per stage (None: silent).

    Returns:
        A ``FitResult``: the optimum (SI), its standard deviations and covariance
        (Gauss-Newton at the optimum, under the noise model), the loss and its
        history, measured and predicted records, the noise model with its levels.
    """
    from .noise import NoiseModel, noise_model_for

    passes = passes_of(exp)
    given = noise if isinstance(noise, (tuple, list)) else (noise,) * len(passes)
    for nm in given:
        if isinstance(nm, str) and nm not in NOISE_MODELS or not isinstance(nm, (str, NoiseModel)):
            raise ValueError(f"noise must be one of {', '.join(NOISE_MODELS)} or a NoiseModel "
                             f"(of all passes, or one per pass); got {nm!r}")
    if len(given) != len(passes):
        raise ValueError(f"noise: {len(given)} models for {len(passes)} passes")
    shared = len(passes) > 1 and (noise == "correlated" or isinstance(noise, NoiseModel))
    white_noise = all(isinstance(nm, str) and nm == "white" for nm in given)
    check_range("gls_rounds", gls_rounds, 1)
    check_range("lm_steps", lm_steps, 1)
    if not white_noise and any(e.band is not None for e in passes):
        raise ValueError("the correlated noise model whitens the full record and does not "
                         "combine with a band-pass (band): use noise='white' with a band")
    t_start = time.perf_counter()
    say = progress if progress is not None else (lambda *a, **k: None)
    if method not in ("lm", "lbfgs"):
        raise ValueError(f"method must be 'lm' or 'lbfgs'; got {method!r}")
    _check_sizes(passes, noise if shared else given)
    from .profiles import CosineProfile

    if align and (len(passes) < 2 or white_noise or not isinstance(profile, CosineProfile)):
        raise ValueError("align: lining up passes needs several records (passes), a cosine "
                         f"profile and the correlated noise model; got {len(passes)} "
                         f"record(s), a {type(profile).__name__}, noise {noise!r}")
    white, theta, at_theta = _fit_white(passes, profile, start=start, grid=grid, method=method,
                                 screen=screen, adam_steps=adam_steps, adam_lr=adam_lr,
                                 max_iter=max_iter, gtol=gtol, ftol=ftol, patience=patience,
                                 max_rejections=max_rejections, progress=progress)
    if white_noise:
        return white
    residuals = [np.asarray(p_) - np.asarray(m_) for p_, m_ in
                 zip(passes_of(white.predicted), passes_of(white.measured))]
    moved = np.zeros(len(passes) - 1)
    if align:  # lined up on the settlement first, so that the noise model sees them aligned
        from .alignment import align as align_passes
        from .alignment import moved_by

        say("lining up the passes on the least-squares settlement")
        p_w, _, moved, _, residuals, _ = align_passes(passes, profile, white.params,
                                                       weigh=white_weight(passes), kappa=1.0,
                                                       say=say)
        passes = moved_by(passes, moved)
        theta, at_theta = jnp.asarray(profile.to_unconstrained(p_w)), None
    if shared:
        models = [noise_model_for(list(passes)) if isinstance(noise, str) else noise]
    else:
        models = [noise_model_for(e) if isinstance(nm, str) else nm
                  for e, nm in zip(passes, given)]
    measured = tuple(e.measured for e in passes)
    data, key = tuple(e.as_pass() for e in passes), profile_arg(profile)
    history, lm = list(white.history), None
    for k in range(gls_rounds):
        models = ([models[0].estimate(np.concatenate(residuals))] if shared else
                  [m.estimate(r) for m, r in zip(models, residuals)])
        for j, m in enumerate(models):
            say(f"noise levels (round {k + 1}{'' if len(models) == 1 else f', pass {j + 1}'}"
                f"{f', {len(passes)} passes over one irregularity' if shared else ''}): "
                f"irregularity x{m.irregularity_scale:.3g} of the PSD, sensor "
                f"{m.sensor_std:.3g} m/s^2")
        weigh = weighing(models)
        kappa = prior_weight(passes, [m.mean_variance for m in models] if not shared else
                             [models[0].mean_variance] * len(passes))
        if k == 0 and gls_starts is not None:
            best = _best_start(theta, gls_starts, profile, _screening(passes, data, screen)[0],
                               key, weigh, kappa, say)
            if best is not None:
                theta, at_theta = best, None
        lm = lm_minimise(
            theta, data, key, weigh=weigh, kappa=kappa, max_steps=lm_steps,
            gtol=0.0, ftol=ftol, say=say, phase="gls", history=history, at_theta=at_theta,
            max_rejections=max_rejections, rough_tol=lambda phi: 0.5,  # it is chi^2 / 2
            patience=patience)
        theta, residuals, at_theta = lm.theta, lm.residuals, lm.at_theta
        say(f"  GLS: objective {lm.trace[0]:.6g} -> {lm.trace[-1]:.6g} in {lm.steps} LM "
            f"steps ({lm.reason}): {profile.describe(profile.to_physical(theta))}")
    p = np.asarray(profile.to_physical(theta))
    offsets = offsets_std = None
    if align:
        say("lining up the passes under the noise model")
        p, cov_all, offsets, offsets_std, residuals, jacobians = align_passes(
            passes, profile, p, weigh=weigh, kappa=kappa, say=say)
        offsets = moved + offsets
    # the estimate is the GLS's: its convergence is the fit's (white.converged keeps the
    # least-squares stage's, which may be cut short when it only supplies a start)
    converged = lm.converged
    if not align:
        jacobians = lm.jacobians_physical(profile)
    H_pen = lm.penalty_hessian_physical(profile)
    if align:
        cov = cov_all[:p.size, :p.size]
        bias = (_shared_biases(passes, residuals, jacobians, cov, models[0]) if shared else
                _biases(passes, residuals, jacobians, cov, models))
        channel_std = None
    elif shared:
        Jw = weigh(jacobians)
        cov = inverse_information(Jw.T @ Jw + kappa * H_pen)
        bias = _shared_biases(passes, residuals, jacobians, cov, models[0])
        channel_std = None
    else:
        cov = covariance_from([whitener(m)(J) for m, J in zip(models, jacobians)],
                              lm.residuals, passes, models, H_pen)
        bias = _biases(passes, residuals, jacobians, cov, models)
        channel_std = _channel_stds(passes, models, jacobians, lm.residuals, H_pen)
    residuals = [e.project(r) for e, r in zip(passes, residuals)]  # as compared
    penalty = float(profile.penalty(jnp.asarray(p)))
    data_loss = float(np.mean([np.mean(r**2) / e.reference_power
                               for r, e in zip(residuals, passes)]))
    result = dataclasses.replace(
        white, params=p, std=np.sqrt(np.clip(np.diag(cov), 0.0, None)), cov=cov,
        loss=data_loss + penalty, data_loss=data_loss,
        residual_rms=float(np.sqrt(np.mean(np.concatenate(residuals) ** 2))),
        iterations=len(history), converged=bool(converged),
        reason=f"GLS: {lm.reason}", history=tuple(history),
        predicted=stack([np.asarray(m) + r for m, r in zip(measured, residuals)]),
        noise=models[0] if shared else stack(models), white=white,
        seconds=time.perf_counter() - t_start, bias=bias, channel_std=channel_std,
        offsets=offsets, offsets_std=offsets_std)
    say(f"GLS {'converged' if converged else 'NOT converged'}; residual RMS "
        f"{result.residual_rms:.4g} m/s^2")
    return result


def _biases(passes, residuals, jacobians, cov, models):
    """Each pass's bias (``bias.estimate``) at the optimum, from its unprojected residual and
    the Jacobians with respect to the physical parameters (None: the settlement taken as
    known), under its noise model (None: white, at the residual variance)."""
    k = cov.shape[0]
    operators = []
    for e, r, nm in zip(passes, residuals, models):
        if nm is not None:
            operators.append(nm.bias_operators())
            continue
        rp = e.project(np.asarray(r))
        s2 = float(rp @ rp) / max(e.residual_dof - k, 1)
        operators.append((s2 * e.bias_basis, lambda x, e=e, s2=s2: e.project(x) / s2))
    info = None if jacobians is None else sum(J.T @ Q(J) for J, (_, Q) in
                                              zip(jacobians, operators))
    return stack([estimate_bias(e.record.elapsed, r, e.bias_count, sigma_B=SB, precision=Q,
                                jacobian=None if jacobians is None else J, cov=cov,
                                information=info, channels=e.channels)
                  for e, r, (SB, Q), J in zip(passes, residuals, operators,
                                              jacobians or (None,) * len(passes))])


def _check_sizes(passes, noise):
    """A given noise model (of all passes together, or one per pass) must have the passes'
    values: refused before anything is fitted."""
    from .noise import NoiseModel

    if isinstance(noise, str):
        return
    if isinstance(noise, NoiseModel):
        sizes = tuple(e.record.values for e in passes)
        if noise.pass_sizes != sizes:
            raise ValueError(f"noise: a model of passes of {list(noise.pass_sizes) or [noise.n]} "
                             f"values; the passes have {list(sizes)} (samples x channels): give "
                             "passes.shared_noise_model of these passes, or one model per pass")
        return
    for k, (e, m) in enumerate(zip(passes, noise)):
        if isinstance(m, NoiseModel) and m.n != e.record.values:
            raise ValueError(f"the noise model of pass {k + 1} has {m.n} values; its record "
                             f"has {e.record.values} (samples x channels)")


def _shared_biases(passes, residuals, jacobians, cov, model):
    """``_biases`` of passes under one noise model of all of them."""
    SB, Q = model.bias_operators()
    J = np.concatenate([np.asarray(j) for j in jacobians])
    return estimate_passes([e.record.elapsed for e in passes], np.concatenate(residuals),
                           model.bias, [e.channels for e in passes], sigma_B=SB, precision=Q,
                           jacobian=J, cov=cov, information=J.T @ Q(J))


def _channel_stds(passes, models, jacobians, residuals, H_pen):
    """(channels, n_params): each channel's standard deviations alone (``FitResult.channel_std``),
    or None when the passes are not several-channel records of one channel count."""
    counts = {e.channels for e in passes}
    if len(counts) != 1 or None in counts or not all(m.channel_models for m in models):
        return None
    out = []
    for k in range(counts.pop()):
        Js, rs, parts = [], [], []
        for e, m, J, r in zip(passes, models, jacobians, residuals):
            rows = slice(k * e.record.n, (k + 1) * e.record.n)
            part = m.channel_models[k]
            Js.append(whitener(part)(np.asarray(J)[rows]))
            rs.append(np.asarray(r)[rows])
            parts.append(part)
        cov = covariance_from(Js, rs, passes, parts, H_pen)
        out.append(np.sqrt(np.clip(np.diag(cov), 0.0, None)))
    return np.stack(out)


def _best_start(theta, gls_starts, profile, data, key, weigh, kappa, say):
    """The lowest of ``gls_starts``' points under the GLS objective, unconstrained, if it is
    lower than ``theta``'s; else None. ``data``: the passes as the multi-start grid sees them
    (``_screening``): like the grid, the batch only has to pick a basin, and in a scan window
    at the paper's resolution its 40 plain runs took 45 s, half the detection's fit (warm,
    2 cores; a Jacobian of three columns ~4 s). No per-start ``check_time_step`` (a static
    solve and an eigendecomposition, 0.35 s each on a scan window): like LM's own trial
    points, a start the compiled run cannot take gives a non-finite objective, which is
    never the lowest."""
    p = np.asarray(profile.to_physical(jnp.asarray(theta)))
    P = np.asarray(gls_starts(p), float).reshape(-1, profile.n_params)
    Theta = [np.asarray(theta)]
    for q in P:
        try:
            Theta.append(np.asarray(profile.to_unconstrained(q)))
        except ValueError:  # outside the profile's bounds
            continue
    inside = len(Theta) - 1
    # one batch size whatever the bounds leave: padded with the optimum itself (argmin takes
    # the first of equal values), so every detection of a scan runs the same program
    Theta += [Theta[0]] * (len(P) - inside)
    phis = objectives(np.stack(Theta), data, key, weigh, kappa)
    best = int(np.argmin(phis))
    say(f"GLS starts: {inside} of {len(P)} within bounds; objective "
        f"{phis[0]:.6g} at the least-squares optimum, {phis[best]:.6g} at the lowest")
    if best == 0:
        return None
    say(f"  starting from {profile.describe(profile.to_physical(jnp.asarray(Theta[best])))}")
    return Theta[best]


def _screening(passes, data, screen):
    """The passes as the multi-start grid sees them, and whether any changed: at the
    preset ``screen`` where it is coarser than a pass's own resolution (a longer step, no
    more modes, not both equal), else as they are."""
    if screen is None:
        return data, False
    from ..resolution import model_resolution

    out, changed = [], False
    for e, d in zip(passes, data):
        modes, dt = model_resolution(e.track, screen)
        # every count of the family's own counts class, whatever its fields
        counts = [(getattr(modes, f.name), getattr(e.modes, f.name))
                  for f in dataclasses.fields(modes)]
        coarser = dt >= e.dt and all(a <= b for a, b in counts) and (
            dt > e.dt or any(a < b for a, b in counts))
        out.append(dataclasses.replace(d, modes=modes, dt=dt) if coarser else d)
        changed |= coarser
    return tuple(out), changed


def _fit_white(passes, profile, *, start, grid, method, screen, adam_steps, adam_lr, max_iter,
               gtol, ftol, patience, progress, max_rejections=None) -> tuple:
    """The least-squares stage (multi-start, then LM or Adam + L-BFGS): ``fit(noise="white")``'s
    result, its unconstrained optimum (an optimum on a bound has no finite inverse of its
    physical parameters) and ``jacobian``'s output there (None after L-BFGS)."""
    t_start = time.perf_counter()
    say = progress if progress is not None else (lambda *a, **k: None)
    lo, hi = profile.window
    for k, e in enumerate(passes):
        try:
            e.check_window((lo, hi), profile.shortest)
        except ValueError as err:
            raise ValueError(f"pass {k + 1}: {err}" if len(passes) > 1 else str(err)) from None
    check_range("max_iter", max_iter, 1)
    check_range("adam_steps", adam_steps, 0)
    for e in passes:
        e.reference_power  # noqa: B018 (raises if there is nothing to fit)
    data, key = tuple(e.as_pass() for e in passes), profile_arg(profile)

    if start is None:
        P = np.asarray(profile.grid() if grid is None else grid, float)
        screened, changed = _screening(passes, data, screen)
        at = f" at the {screen!r} resolution" if changed else ""
        say(f"multi-start: {P.shape[0]} starts in one vmap batch{at}")
        S, grid_loss = _scaled_starts(P, screened, profile, key)
        if at and not np.any(np.isfinite(grid_loss)):
            say("  every screening loss is non-finite: evaluating the starts at the passes' "
                "own resolution")
            S, grid_loss = _scaled_starts(P, data, profile, key)
        if not np.any(np.isfinite(grid_loss)):
            raise FloatingPointError("every multi-start loss is non-finite")
        best = int(np.nanargmin(grid_loss))
        p0 = S[best]
        say(f"  best start loss {grid_loss[best]:.4g} at its best scale: {profile.describe(p0)}")
    else:
        p0 = np.asarray(start, float)
        if p0.shape != (profile.n_params,):
            raise ValueError(f"start must have {profile.n_params} parameters "
                             f"({', '.join(profile.names)}); got shape {p0.shape}")
        P, grid_loss = p0[None, :], np.full(1, np.nan)
    theta0 = profile.to_unconstrained(p0)
    for e in passes:  # the compiled pieces below run traced, where simulate cannot check it
        e.check_time_step(profile.settlement(jnp.asarray(p0)))

    history = []
    if method == "lm":
        n_samples = sum(e.record.values for e in passes)
        lm = lm_minimise(theta0, data, key, weigh=white_weight(passes), kappa=1.0,
                                  max_steps=max_iter, gtol=gtol, ftol=ftol, say=say, phase="lm",
                                  history=history, damping=START_DAMPING,
                                  max_rejections=max_rejections,
                                  # the loss at its optimum is the noise's: chi^2 / 2 = N / 2
                                  rough_tol=lambda phi: phi / n_samples,
                                  patience=patience)
        theta, converged, reason, it = lm.theta, lm.converged, lm.reason, lm.steps
        at_theta = lm.at_theta
        raw, jacobians = lm.residuals, lm.jacobians_physical(profile)
        rs = [e.project(r) for e, r in zip(passes, raw)]
        cov = covariance_from([e.project(J) for e, J in zip(passes, jacobians)], rs, passes,
                              (None,) * len(passes), lm.penalty_hessian_physical(profile))
    else:
        at_theta = None
        theta, converged, reason, it = lbfgs_minimise(theta0, data, key, history, say, profile,
                                              adam_steps=adam_steps, adam_lr=adam_lr,
                                              max_iter=max_iter, gtol=gtol, ftol=ftol,
                                              patience=patience)
        p_opt = np.asarray(profile.to_physical(theta))
        cov, rs = gauss_newton_covariance(passes, profile, p_opt, return_residual=True)
        rs = passes_of(rs)
        settlement = profile.settlement(jnp.asarray(p_opt))
        raw, jacobians = [np.asarray(e.residual(settlement)) for e in passes], None
    p = np.asarray(profile.to_physical(jnp.asarray(theta)))
    measured = [np.asarray(e.measured) for e in passes]
    penalty = float(profile.penalty(jnp.asarray(p)))
    data_loss = float(np.mean([np.mean(r**2) / e.reference_power for r, e in zip(rs, passes)]))
    final = data_loss + penalty
    result = FitResult(
        profile=profile, params=p, std=np.sqrt(np.clip(np.diag(cov), 0.0, None)), cov=cov,
        loss=final, data_loss=data_loss,
        residual_rms=float(np.sqrt(np.mean(np.concatenate(rs) ** 2))), iterations=it,
        converged=converged, reason=reason, start=p0, grid=P, grid_loss=grid_loss,
        history=tuple(history), predicted=stack([m + r for m, r in zip(measured, rs)]),
        measured=stack(measured), seconds=time.perf_counter() - t_start, method=method,
        bias=_biases(passes, raw, jacobians, cov, (None,) * len(passes)))
    say(f"{'converged' if converged else 'NOT converged'} after {it} iterations ({reason}); "
        f"loss {final:.4g}, residual RMS {result.residual_rms:.4g} m/s^2")
    return result, np.asarray(theta), at_theta
