"""Lining up repeated passes: each pass's chainage offset, estimated with the settlement.

Passes of one line on different days locate themselves each with its own error (GNSS,
an odometer re-set at another kilometre post): the same settlement lies at another
chainage in each record. Fitted as one settlement, the passes then disagree about where
it is, and the fit lands between them, shallower and wider than the settlement. Here
each pass after the first gets an offset ``o_p`` (m): its record is compared with the
settlement moved by ``-o_p`` (its positions plus ``o_p`` are the first pass's
chainage), and the offsets are estimated with the profile's parameters by Gauss-Newton
on the fit's own objective (the whitened residual of every pass under the fit's noise
model, at its estimated levels, plus the profile's penalty), from the fit's optimum
and zero offsets. Their covariance comes with the parameters': what not knowing the
alignment costs the settlement (chiefly its centre) is in the stds.

Cosine profiles only (an offset moves every cosine's centre alike). The noise model is
the fit's, its cross-pass terms at the positions as recorded; how far they may be off
is its alignment attenuation (``passes``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .covariance import inverse_information
from .profiles import CosineProfile

__all__ = ["align", "moved_by", "MAX_STEPS"]

MAX_STEPS = 6  # Gauss-Newton steps at most; a step halves until the objective falls
# a step predicting less decrease than this share of the objective ends it (the fit's ftol)
_FTOL = 1e-5


def moved_by(passes, offsets):
    """The passes with each later one's positions moved by its offset (m): the model runs
    where the first pass's chainage puts it (a mirrored pass's model coordinate runs the
    other way, so its start moves back)."""
    out = [passes[0]]
    for e, o in zip(passes[1:], offsets):
        moved = dataclasses.replace(e, x0=e.x0 + (-1.0 if e.mirror is not None else 1.0) * float(o))
        moved.check_on_track()
        out.append(moved)
    return tuple(out)


def _centres(profile):
    return np.arange(profile.count) * 3 + 2


def _shifted(p, profile, shift):
    q = np.array(p, float)
    q[_centres(profile)] += shift
    return q


def _pass_eval(e, profile, q):
    """Residual (model - measured, m/s^2) and its Jacobian with respect to the physical
    parameters ``q``, of one pass."""
    def residual(x):
        return e.residual(profile.settlement(x))

    def twice(x):
        r = residual(x)
        return r, r

    J, r = jax.jacfwd(twice, has_aux=True)(jnp.asarray(q))
    return np.asarray(r), np.asarray(J)


def align(passes, profile, p, *, weigh, kappa, say=None):
    """``(params, cov, offsets, offsets_std, residuals, jacobians)``: the profile's physical
    parameters ``params`` (in the first pass's chainage) and each later pass's offset (m,
    added to its positions to put them on the first pass's chainage) with their joint
    covariance ``cov`` (parameters first, then offsets), estimated from ``p`` (physical,
    the fit's optimum) on ``0.5 |weigh(r)|^2 + kappa penalty``; the passes' residuals and
    Jacobians (with respect to the parameters) at the result."""
    if not isinstance(profile, CosineProfile):
        raise ValueError("align: the passes' offsets are estimated for a cosine profile "
                         f"(CosineProfile); got {type(profile).__name__}")
    if len(passes) < 2:
        raise ValueError("align: lining up passes needs at least two of them")
    say = say or (lambda *a, **k: None)
    n_p, K = profile.n_params, len(passes)
    cols = _centres(profile)
    pen_grad = jax.grad(profile.penalty)
    pen_hess = jax.hessian(profile.penalty)

    def evaluate(x):
        q, o = x[:n_p], np.concatenate([[0.0], x[n_p:]])
        rs, Js, blocks = [], [], []
        for k, e in enumerate(passes):
            r, J = _pass_eval(e, profile, _shifted(q, profile, -o[k]))
            shift = np.zeros((r.size, K - 1))
            if k:
                shift[:, k - 1] = -J[:, cols].sum(axis=1)  # d r / d o_k
            rs.append(r)
            Js.append(J)
            blocks.append(np.concatenate([J, shift], axis=1))
        rw, Jw = weigh(rs), weigh(blocks)
        pen = float(profile.penalty(jnp.asarray(q)))
        g = Jw.T @ rw
        g[:n_p] += kappa * np.asarray(pen_grad(jnp.asarray(q)))
        H = Jw.T @ Jw
        H[:n_p, :n_p] += kappa * np.asarray(pen_hess(jnp.asarray(q)))
        return 0.5 * float(rw @ rw) + kappa * pen, g, H, rs, Js

    x = np.concatenate([np.asarray(p, float), np.zeros(K - 1)])
    phi, g, H, rs, Js = evaluate(x)
    for step_no in range(MAX_STEPS):
        step = -np.linalg.solve(H, g)
        pred = -0.5 * float(g @ step)
        if pred <= _FTOL * abs(phi):
            break
        for _ in range(6):
            trial = evaluate(x + step)
            if np.isfinite(trial[0]) and trial[0] < phi:
                break
            step = 0.5 * step
        else:
            say(f"  alignment: no step lowers the objective after {step_no} steps")
            break
        x = x + step
        phi, g, H, rs, Js = trial
        say(f"  alignment step {step_no + 1}: objective {phi:.6g}, offsets "
            + ", ".join(f"{o:+.3f}" for o in x[n_p:]) + " m")
    cov = inverse_information(H)
    return (x[:n_p], cov, x[n_p:], np.sqrt(np.clip(np.diag(cov)[n_p:], 0.0, None)), rs, Js)
