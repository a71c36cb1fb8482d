"""One fixed-point mechanism for the inner solves, with implicit derivatives and result codes.

Both contact solves (the flexibility solve of ``static`` and the modal static
state of ``dynamics``) iterate ``x <- step(x, params)`` where ``step`` is a
Newton step of the residual linearised at ``x`` (for the exact step law, a
linear solve with the contact set of ``x``). The loop runs on stop-gradient
parameters; the converged point then takes one more step with the live
parameters. At a root the derivative of that step is the implicit-function-
theorem derivative ``-J^{-1} dR/dtheta`` (its other term is multiplied by the
residual, which is zero), so gradients are exact, cost one linear solve, and
do not depend on the number of iterations.

``RESULTS`` are integer codes that survive ``jit`` and ``vmap`` (an array per
case, not an exception): ``successful``, ``max_iterations``, ``cycling`` (the
iterate alternated between two states, which the exact step law can do when a
node sits at the contact boundary), ``invalid_input`` (a parameter outside its
range, reported instead of raised when a caller passes ``throw=False``).
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["RESULTS", "FixedPointSolution", "fixed_point", "describe_result"]


class RESULTS(enum.IntEnum):
    successful = 0
    max_iterations = 1
    cycling = 2
    invalid_input = 3


_MESSAGES = {
    RESULTS.successful: "converged",
    RESULTS.max_iterations: "did not converge within max_iter iterations",
    RESULTS.cycling: "cycled between two contact states without converging",
    RESULTS.invalid_input: "a parameter lies outside its allowed range",
}


def describe_result(code) -> str:
    """The message of a ``RESULTS`` code (a Python int or a 0-d array)."""
    return _MESSAGES[RESULTS(int(code))]


class FixedPointSolution(NamedTuple):
    x: Any  # the fixed point, with live (differentiable) parameters
    aux: Any  # what the last step returned besides the iterate
    iterations: jnp.ndarray  # steps taken by the loop (the live step not counted)
    result: jnp.ndarray  # a RESULTS code


def fixed_point(step: Callable, x0, params, *, close: Callable, max_iter: int,
                detect_cycles: bool = False) -> FixedPointSolution:
    """Iterate ``x, aux = step(x, params)`` from ``x0`` until ``close(x_new, x)``.

    ``params`` is a pytree of everything the step depends on (the loop sees it
    through ``stop_gradient``). With ``detect_cycles``, a step that returns to
    the iterate of two steps before ends the loop with ``RESULTS.cycling``.
    """
    frozen = jax.lax.stop_gradient(params)

    def cond(carry):
        _, _, it, done, _ = carry
        return (~done) & (it < max_iter)

    def body(carry):
        x, x_prev, it, _, _ = carry
        x_new, _ = step(x, frozen)
        converged = close(x_new, x)
        cycling = (~converged) & (it > 1) & close(x_new, x_prev) if detect_cycles else False
        return x_new, x, it + 1, converged | cycling, jnp.asarray(cycling)

    x0 = jax.lax.stop_gradient(x0)
    init = (x0, x0, jnp.asarray(0), jnp.asarray(False), jnp.asarray(False))
    x_star, _, iterations, done, cycling = jax.lax.while_loop(cond, body, init)
    result = jnp.where(cycling, RESULTS.cycling,
                       jnp.where(done, RESULTS.successful, RESULTS.max_iterations))
    x, aux = step(jax.lax.stop_gradient(x_star), params)
    return FixedPointSolution(x, aux, iterations, result)
