"""The optimisers of the fit, compiled once per layout.

``lm_minimise``: convergence-controlled Levenberg-Marquardt, a host loop over one
compiled ``jacobian`` per step (residuals and forward-mode Jacobians of all passes)
and batched ``trial_residuals`` for backtracking; ``levenberg_marquardt``: a fixed
number of LM steps as one traced ``lax.scan`` (what ``gls_solver`` compiles and
``vmap`` can batch); ``lbfgs_minimise``: Adam then L-BFGS (optax), for many
parameters. Profiles that are not registered pytrees enter the compiled pieces
through ``profile_arg``.

Why the shipped fit's Levenberg-Marquardt is a host loop and not one traced program
(measured on this project's 2-core CPU machine, a 1 km record with three settlements
at the paper's resolution): ``lm_minimise``'s exact logic as one ``lax.while_loop``
with ``lax.cond`` branches gave the same fits (to 1e-8 relative) but took 159 s for the
three against 125 s, the difference compilation (its program holds the Jacobian twice
and the backtracking batch, in two variants: white and whitened). Batched by ``vmap``,
the branches become selects, so every member pays for the backtracking and the second
Jacobian at every step, some three times a step's work, while a batch on these cores
runs only ~1.5 times faster per member than one at a time (``sweep``: 0.31 s a case
in a batch of 256 against 0.48 s alone): a batch of detections' fits would cost about
twice their sequential fits. On an accelerator the balance turns, and ``levenberg_marquardt``
(fixed steps, no branches) is the batched path there is.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .experiment import loss, passes_of, predict

__all__ = ["levenberg_marquardt"]


class StaticProfile:
    """A profile that is not a registered pytree, as a jitted function's argument: a pytree
    node with no leaves, the profile itself its static part, so it compiles once per
    distinct value (hashable profiles, compared by value) or per object (unhashable ones)."""

    def __init__(self, value):
        self.value = value
        try:
            self._key = hash(value)
            self._by_value = True
        except TypeError:
            self._key, self._by_value = id(value), False

    def __hash__(self):
        return self._key

    def __eq__(self, other):
        if not isinstance(other, StaticProfile) or self._by_value != other._by_value:
            return False
        return self.value == other.value if self._by_value else self.value is other.value


jax.tree_util.register_pytree_node(StaticProfile, lambda s: ((), s), lambda s, _: s)


def profile_arg(profile):
    """``profile`` as the jitted pieces take it. A registered pytree (``CosineProfile``) goes
    as it is: its window is a leaf, so a fit over another window of the same length reuses
    the programs (a scan compiles its fit once, not once per detection: each new program
    also keeps ~1 000 memory mappings of compiled code for the life of the process, and a
    long scan once ran into the kernel's vm.max_map_count). Any other is static."""
    return profile if getattr(type(profile), "_jaxtrack_pytree", False) else StaticProfile(profile)


def unwrap_profile(profile):
    return profile.value if isinstance(profile, StaticProfile) else profile


@jax.jit
def jacobian(theta, passes, *, profile):
    """Everything a Gauss-Newton step needs at ``theta`` (unconstrained), in one program
    per layout and profile: each pass's residual (n_i,) m/s^2 and its Jacobian
    (n_i, n_params) by forward mode (one column per parameter, batched), and the
    penalty's value, gradient and Hessian. The weighting (white or whitened by a
    noise model) is applied outside, so the least-squares and GLS stages and the
    covariance share this one compiled program."""
    profile = unwrap_profile(profile)

    def residuals(th):
        s = profile.settlement(profile.to_physical(th))
        r = tuple(predict(d, s) - d.measured for d in passes)
        return r, r

    def penalty(th):
        return profile.penalty(profile.to_physical(th))

    J, r = jax.jacfwd(residuals, has_aux=True)(theta)
    return r, J, penalty(theta), jax.grad(penalty)(theta), jax.hessian(penalty)(theta)


@dataclasses.dataclass(frozen=True)
class LMResult:
    theta: np.ndarray
    residuals: list  # raw (unweighted) residual of each pass at theta, m/s^2
    jacobians: list  # their Jacobians (n_i, n_params) with respect to theta
    trace: list  # objective at each accepted point
    steps: int
    converged: bool
    reason: str
    at_theta: tuple  # jacobian's output at theta

    def _dp_dtheta(self, profile):
        return np.asarray(jax.jacfwd(profile.to_physical)(jnp.asarray(self.theta)))

    def jacobians_physical(self, profile):
        """The residuals' Jacobians with respect to the physical parameters: J_theta D^-1,
        D = dp/dtheta (the reparametrisation is a bijection)."""
        D = self._dp_dtheta(profile)
        return [np.linalg.solve(D.T, J.T).T for J in self.jacobians]

    def penalty_hessian_physical(self, profile):
        return np.asarray(jax.hessian(profile.penalty)(jnp.asarray(profile.to_physical(
            jnp.asarray(self.theta)))))


def lm_minimise(theta, passes, key, *, weigh, kappa, max_steps, gtol, ftol, say,
                         phase, history, damping=1e-3, at_theta=None,
                         max_rejections=None, rough_tol=None, patience=3) -> LMResult:
    """Minimise 0.5 |weigh(r_1(theta), ..., r_K(theta))|^2 + kappa penalty(theta) (``weigh``
    takes every pass's residual, or Jacobian, and returns them weighed as one:
    ``covariance.per_pass``, ``covariance.jointly``), convergence-
    controlled: the Gauss-Newton system is solved here (numpy, n_params^2), one
    ``jacobian`` evaluation per step. It stops when the largest gradient component is
    at most ``gtol``, when the undamped Gauss-Newton step predicts a decrease of at most
    ``ftol`` relative (the optimum at Gauss-Newton's quadratic accuracy), after
    ``max_steps`` steps, or when no damping makes a step that lowers the objective.
    Marquardt's diagonal damping is lowered (/3) after an accepted step. A step that does
    not lower the objective is backtracked: the objective at ``BACKTRACK`` fractions of it,
    one vmapped batch of plain runs (no Jacobian); the best is taken if it is lower and the
    damping raised to shorten the next step alike, else the damping is raised x16 and the
    step counts as rejected. Raising the damping alone (x4 from 1e-3) barely shortens a
    step, so each rejected trial, a Jacobian, repeated almost the same step: in scan
    windows of short, deep settlements the GLS objective is smooth (its Jacobian matches
    finite differences) but curved away from Gauss-Newton's quadratic past a third of the
    step, and LM stopped with a predicted decrease of 6 in chi^2 / 2 that a third of the
    step realised in half. ``max_rejections`` rejected steps running (if given) stop
    it; that counts as converged when the undamped step's predicted decrease is at most
    ``rough_tol(phi)``: the objective's change that is chi^2 / 2 = 0.5, an optimum known to
    within a standard deviation (None: never). It also stops, converged, when ``patience``
    accepted steps running each lowered the objective by less than ``ftol`` relative
    while the undamped step predicts at most ``rough_tol(phi)`` (given rough_tol): on the
    free-form two-bump twin the undamped Gauss-Newton step overshoots a curved valley, so
    Marquardt's damping cycles and the objective creeps (1e-6 relative in 36 steps, the
    profile's peak by 0.005 mm) until the undamped prediction, 12 times ftol when the
    creep began, reaches ftol. ``at_theta``: ``jacobian``'s output at
    ``theta`` if known (an earlier stage ended there: its ``LMResult.at_theta``), which
    saves one evaluation."""
    profile = unwrap_profile(key)

    def evaluate(th, known=None):
        r, J, pen, g_pen, H_pen = (jacobian(jnp.asarray(th), passes, profile=key)
                                   if known is None else known)
        r, J = [np.asarray(x) for x in r], [np.asarray(x) for x in J]
        rw, Jw = weigh(r), weigh(J)
        phi = 0.5 * float(rw @ rw) + kappa * float(pen)
        g = Jw.T @ rw + kappa * np.asarray(g_pen)
        H = Jw.T @ Jw + kappa * np.asarray(H_pen)
        return phi, g, H, (r, J, pen, g_pen, H_pen)

    def backtrack(th, step):
        phis = objectives(th + np.outer(BACKTRACK, step), passes, key, weigh, kappa)
        k = int(np.argmin(phis))
        return BACKTRACK[k], phis[k]

    theta = np.asarray(theta, float)
    phi, g, H, raw = evaluate(theta, at_theta)
    if not math.isfinite(phi):
        raise FloatingPointError(f"the {phase} objective is non-finite at the start")
    lam, trace, steps, rejected, creeping = damping, [phi], 0, 0, 0
    converged, reason = False, f"{max_steps} steps reached"
    while True:
        gmax = float(np.max(np.abs(g)))
        try:
            pred = 0.5 * float(g @ np.linalg.solve(H, g))
        except np.linalg.LinAlgError:
            pred = math.inf
        if gmax <= gtol:
            converged, reason = True, f"gradient <= gtol ({gtol:g})"
            break
        if 0.0 <= pred <= ftol * abs(phi):
            converged, reason = True, f"predicted decrease <= ftol ({ftol:g})"
            break
        if creeping >= patience and rough_tol is not None and 0.0 <= pred <= rough_tol(phi):
            converged = True
            reason = (f"{creeping} steps running lowered the objective by < ftol ({ftol:g}), "
                      f"predicted decrease {pred:.3g}")
            break
        if steps >= max_steps:
            break
        scale = np.diag(H) + 1e-12 * np.max(np.diag(H))
        step = -np.linalg.solve(H + lam * np.diag(scale), g)
        trial = evaluate(theta + step)
        steps += 1
        log_step(history, say, len(history) + 1, phase, phi, gmax, profile, theta)
        if not (math.isfinite(trial[0]) and trial[0] < phi):
            t, phi_t = backtrack(theta, step)
            if phi_t < phi:
                step = t * step
                trial = evaluate(theta + step)
                # damping that shortens a Marquardt-scaled step about as much
                lam = max(4.0 * lam, 1.0 / t - 1.0) * 3.0  # /3 on acceptance below
        if math.isfinite(trial[0]) and trial[0] < phi:
            creeping = creeping + 1 if phi - trial[0] < ftol * abs(phi) else 0
            theta = theta + step
            phi, g, H, raw = trial
            trace.append(phi)
            lam /= 3.0
            rejected = 0
        else:
            lam *= 16.0
            rejected, creeping = rejected + 1, 0
            if max_rejections is not None and rejected >= max_rejections:
                converged = rough_tol is not None and 0.0 <= pred <= rough_tol(phi)
                reason = (f"{rejected} damped steps running did not lower the objective "
                          f"(predicted decrease {pred:.3g})")
                break
            if lam > 1e12:
                reason = "no step lowers the objective"
                break
    return LMResult(theta, raw[0], raw[1], trace, steps, converged, reason, raw)


# fractions of a rejected Levenberg-Marquardt step tried at once (one batch of plain runs)
BACKTRACK = (0.5, 0.25, 0.1, 0.03)


def objectives(Theta, passes, key, weigh, kappa):
    """(k,) ``lm_minimise``'s objective at the points ``Theta`` (k, n_params;
    unconstrained), from one batch of plain runs; inf where it is not finite."""
    R, pens = trial_residuals(jnp.asarray(Theta), passes, profile=key)
    R, pens = [np.asarray(x) for x in R], np.asarray(pens)
    phis = np.array([0.5 * float(np.sum(weigh([x[i] for x in R]) ** 2))
                     + kappa * float(pens[i]) for i in range(len(pens))])
    return np.where(np.isfinite(phis), phis, np.inf)


@jax.jit
def trial_residuals(Theta, passes, *, profile):
    """Each pass's residual (k, n_i) at the points ``Theta`` (k, n_params; unconstrained)
    and the penalty there (k,): one vmapped batch of plain runs."""
    profile = unwrap_profile(profile)

    def one(th):
        p = profile.to_physical(th)
        s = profile.settlement(p)
        return tuple(predict(d, s) - d.measured for d in passes), profile.penalty(p)

    return jax.vmap(one)(Theta)


def gls_solver(passes, profile, lm_steps):
    """LM on the passes' whitened residuals, compiled once per layout: the records, the
    noise models' arrays and the prior weight are arguments, so re-estimated levels,
    other records and other windows reuse the program.

    ``solve(theta, measured, Ut, inv_sd, kappa)``: one array per pass in each of the
    three tuples (``Ut`` the transposed eigenvectors of a pass's R, ``inv_sd`` the
    inverse standard deviations along them).
    """
    data = tuple(e.as_pass() for e in passes_of(passes))
    key = profile_arg(profile)
    return lambda theta, measured, Ut, inv_sd, kappa: _gls_solve(
        theta, data, measured, Ut, inv_sd, kappa, profile=key, lm_steps=lm_steps)


@functools.partial(jax.jit, static_argnames=("lm_steps",))
def _gls_solve(theta, passes, measured, Ut, inv_sd, kappa, *, profile, lm_steps):
    profile = unwrap_profile(profile)

    def residual(th):
        s = profile.settlement(profile.to_physical(th))
        return jnp.concatenate([w * (U @ (predict(d, s) - m)) for d, m, U, w in
                                zip(passes, measured, Ut, inv_sd)])

    def penalty(th):
        return profile.penalty(profile.to_physical(th))

    return levenberg_marquardt(residual, theta, lm_steps, penalty=penalty, weight=kappa)


def levenberg_marquardt(residual, theta0, steps, *, penalty=None, weight=1.0, damping=1e-3):
    """Minimise ``0.5 |residual(theta)|^2 + weight * penalty(theta)`` in ``steps`` steps.

    Gauss-Newton with Marquardt's diagonal damping, raised (x4) after a step that
    does not lower the objective (the step is then not taken) and lowered (/3)
    after one that does. A fixed number of steps and no Python control flow,
    so it runs under ``jit`` and ``vmap`` (a batch of fits in one program).
    Returns ``(theta, objective)``: the final point and the objective at the
    start of each step and at the end (steps + 1,).
    """
    theta0 = jnp.asarray(theta0)
    pen = (lambda th: jnp.zeros((), theta0.dtype)) if penalty is None else penalty

    def evaluate(th):
        J, r = jax.jacfwd(lambda t: (residual(t),) * 2, has_aux=True)(th)
        phi = 0.5 * r @ r + weight * pen(th)
        g = J.T @ r + weight * jax.grad(pen)(th)
        H = J.T @ J + weight * jax.hessian(pen)(th)
        return phi, g, H

    def body(carry, _):
        th, phi, g, H, lam = carry
        scale = jnp.diag(H) + 1e-12 * jnp.max(jnp.diag(H))
        step = -jnp.linalg.solve(H + lam * jnp.diag(scale), g)
        phi_n, g_n, H_n = evaluate(th + step)
        take = jnp.isfinite(phi_n) & (phi_n < phi)
        keep = lambda new, old: jnp.where(take, new, old)  # noqa: E731
        new = (keep(th + step, th), keep(phi_n, phi), keep(g_n, g), keep(H_n, H),
               jnp.where(take, lam / 3.0, lam * 4.0))
        return new, phi

    phi0, g0, H0 = evaluate(theta0)
    (th, phi, *_), trace = jax.lax.scan(body, (theta0, phi0, g0, H0, jnp.asarray(damping)),
                                        None, length=steps)
    return th, jnp.concatenate([trace, phi[None]])


def lbfgs_minimise(theta0, data, key, history, say, profile, *, adam_steps, adam_lr, max_iter, gtol,
           ftol, patience):
    """Adam warm-up then L-BFGS (optax): ``(theta, converged, reason, iterations)``."""
    it = 0
    theta = jnp.asarray(theta0)
    # strong types throughout: optax's initial state holds weakly typed scalars,
    # and a state whose types change between calls would recompile the step
    state = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)),
                         (optax.adam(adam_lr).init(theta), optax.lbfgs().init(theta)))
    converged, reason, still, last = False, f"max_iter ({max_iter}) reached", 0, None
    for k in range(adam_steps + max_iter):
        in_adam = k < adam_steps
        new_theta, new_state, value, g = _step(theta, state, in_adam, data, profile=key,
                                               adam_lr=float(adam_lr))
        value = float(value)
        if not math.isfinite(value):
            raise FloatingPointError(f"the loss became non-finite at iteration {it + 1}")
        gmax = float(jnp.max(jnp.abs(g)))
        if not in_adam and gmax <= gtol:  # the point just evaluated is the optimum: keep it
            converged, reason = True, f"gradient <= gtol ({gtol:g})"
            break
        it += 1
        log_step(history, say, it, "adam" if in_adam else "lbfgs", value, gmax, profile, theta)
        theta, state = new_theta, new_state
        if in_adam:
            continue
        still = still + 1 if last is not None and abs(last - value) <= ftol * abs(value) else 0
        last = value
        if still >= patience:
            converged, reason = True, f"loss change <= ftol ({ftol:g}) for {patience} iterations"
            break
    return np.asarray(theta), converged, reason, it


def log_step(history, say, it, phase, value, gmax, profile, theta):
    history.append((it, phase, value, gmax))
    say(f"  {it:4d} {phase:5s} loss {value:.6g}  |grad| {gmax:.3g}  "
        f"{profile.describe(profile.to_physical(theta))}")


@functools.partial(jax.jit, static_argnames=("adam_lr",))
def _step(theta, state, in_adam, passes, *, profile, adam_lr):
    """One step of either phase: Adam (warm-up) or L-BFGS with a zoom line search.

    Both share the value and gradient at the current point, which L-BFGS keeps
    in its state from the line search, so each iteration costs one gradient
    plus whatever extra points the line search tries. Compiled once per layout
    and profile (the passes are arguments).
    """
    profile = unwrap_profile(profile)

    def loss_theta(th):
        return loss(profile.to_physical(th), passes, profile)

    adam, lbfgs = optax.adam(adam_lr), optax.lbfgs()
    adam_state, lbfgs_state = state
    value, g = optax.value_and_grad_from_state(loss_theta)(theta, state=lbfgs_state)

    def by_adam():
        updates, new = adam.update(g, adam_state, theta)
        return updates, (new, lbfgs_state)

    def by_lbfgs():
        updates, new = lbfgs.update(g, lbfgs_state, theta, value=value, grad=g,
                                    value_fn=loss_theta)
        return updates, (adam_state, new)

    updates, state = jax.lax.cond(in_adam, by_adam, by_lbfgs)
    return optax.apply_updates(theta, updates), state, value, g
