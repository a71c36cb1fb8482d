"""The time-step check: Zhai's explicit integrator is stable for the linearised model's
highest frequency w_max when dt <= its limit (``integrator.zhai_stability_limit``).

The highest mode comes from a Lanczos iteration on JVP products with the model
linearised at the initial state, inside one program (no Jacobian formed), with the
dense eigendecomposition as its fallback; ``linearised`` gives the model's matrices
themselves (the noise model uses them).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import pathlib
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._pytree import pytree_dataclass
from .dynamics import DEFAULT_DT, Model, initial_state
from .integrator import zhai_stability_limit
from .settlement import UniformSettlement

if TYPE_CHECKING:
    from .modal import ModeCounts
    from .scenario import Scenario

__all__ = ["check_time_step", "linearised", "remember_checks", "LANCZOS_STEPS", "LANCZOS_TOL"]

# Where checks are remembered (None: nowhere), a process setting as JAX's own compilation
# cache directory is: the command line sets it beside that cache, the library never does.
_REMEMBERED = {"directory": None}


def remember_checks(directory: str | os.PathLike | None) -> None:
    """Keep each time-step check's result in ``directory`` (None: off, the default).

    A check linearises the model and iterates on its highest mode: 0.6-0.9 s of tracing and
    loading its program in a fresh process, a tenth of a command-line run, for a result
    that only depends on the model. What is kept is that result (the highest frequency and
    its damping ratio), in a file named by a digest of everything it depends on: the
    scenario's structure and values, the initial state, the modal resolution, jaxtrack's
    source and JAX's version; ``dt`` is checked against it on every call. A model holding
    a class defined outside jaxtrack (a user's own track family) is checked afresh each
    time: its code is not in the digest.
    """
    _REMEMBERED["directory"] = None if directory is None else pathlib.Path(directory)


@functools.cache
def _source_digest() -> str:
    package = pathlib.Path(__file__).parent
    h = hashlib.sha256(f"jax {jax.__version__}".encode())
    for path in sorted(package.rglob("*.py")):
        h.update(path.relative_to(package).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _node_types(treedef):
    data = treedef.node_data()
    own = [] if data is None else [data[0]]
    return own + [t for child in treedef.children() for t in _node_types(child)]


def _check_file(scenario, X0, modes):
    """The file of this model's remembered check; None where it cannot be named safely: a
    class from outside jaxtrack in the model (its code is not in the digest, and the
    structure's text names classes by their short names) or a leaf that is not numbers."""
    where = _REMEMBERED["directory"]
    if where is None:
        return None
    leaves, treedef = jax.tree_util.tree_flatten((scenario, X0))
    types = _node_types(treedef) + [type(modes)]
    if any(t.__module__.split(".")[0] not in ("jaxtrack", "builtins") for t in types):
        return None
    arrays = [np.asarray(leaf) for leaf in leaves]
    if any(a.dtype.kind not in "biuf" for a in arrays):
        return None
    names = " ".join(f"{t.__module__}.{t.__qualname__}" for t in types)
    h = hashlib.sha256(f"{_source_digest()} {names} {treedef} {modes!r}".encode())
    for a in arrays:
        h.update(f"{a.dtype} {a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return where / f"time-step-{h.hexdigest()[:32]}.json"


@pytree_dataclass
class _AtRest:
    """What the model linearised at t = 0 reads of its settlement and irregularity: the
    settlement at the track's two ends (its end line), the tensionless springs' offsets
    and the rail irregularity under each wheel."""

    ends: Float[Array, " 2"]
    offsets: Float[Array, " Mc"]
    under_wheels: Float[Array, " n_wheels"]


def _at_rest(scenario):
    """``(scenario, at_rest)``: the scenario with a level subgrade, a smooth rail and its
    values as strongly typed arrays, and what the linearised model reads of the profiles
    it no longer holds.

    The check's programs then depend on the track family and layout, the vehicle, the
    laws and the modal resolution alone, not on the structure of a settlement profile (a
    cosine, a sum of them, free-form nodes) or of an irregularity: a fit or a scan that
    tries many profiles on one track compiles one check, not one per profile.
    """
    level = scenario.replace(settlement=UniformSettlement(0.0), irregularity=None)
    as_array = functools.partial(jnp.asarray, dtype=jnp.result_type(float))
    return jax.tree.map(as_array, (level, _profiles_at_rest(scenario)))


@jax.jit
def _profiles_at_rest(scenario):
    """``_AtRest`` of ``scenario``: a small program per profile structure, where evaluating
    the profiles op by op compiled a dozen."""
    track, settlement, rail = scenario.track, scenario.settlement, scenario.irregularity
    xw = scenario.x0 + jnp.asarray(scenario.vehicle.wheel_offsets())
    return _AtRest(ends=jnp.stack([settlement(jnp.asarray(track.x_start)),
                                   settlement(jnp.asarray(track.x_end))]),
                   offsets=track.contact_offsets(settlement, track.end_line(settlement)),
                   under_wheels=jnp.zeros_like(xw) if rail is None else rail(xw))


def _model(level, at_rest, modes):
    """The ``Model`` of ``level`` with the end line, spring offsets and irregularity of
    ``at_rest``: the same accelerations at t = 0 as the scenario ``_at_rest`` was given."""
    model = Model(level, modes, DEFAULT_DT)
    track = level.track
    ends = jnp.asarray([track.x_start, track.x_end])
    model.line = track.end_line(lambda x: jnp.interp(x, ends, at_rest.ends))
    model.z0 = at_rest.offsets
    model.irregularity_at = lambda x: at_rest.under_wheels
    return model


def check_time_step(scenario: Scenario, *, modes: ModeCounts, dt: float,
                    X0: Float[Array, " n_state"] | None = None) -> tuple[float, float, float]:
    """Refuse a ``dt`` past the integrator's stability limit for the linearised model.

    The highest frequency w_max of the model linearised at the initial state
    (track modes, suspension, subgrade in its contact state, Hertz springs at
    the static wheel load) and that mode's damping ratio zeta give the limit
    w_max dt <= zhai_stability_limit(zeta) (2.0 undamped).

    Args:
        scenario: the ``Scenario`` to be run.
        modes: its modal resolution.
        dt: s, the time step to check.
        X0: its initial state (default: the static equilibrium, computed).

    After ``remember_checks(directory)`` the result for a model checked before is read
    from there.

    Returns:
        ``(w_max, zeta, dt_max)``: the highest frequency (rad/s), its damping ratio and
        the largest stable time step (s).

    Raises:
        ValueError: naming ``dt``, the limit and the mode that sets it.
    """
    scenario = scenario.replace(hertz=scenario.wheel_rail)
    if X0 is None:
        X0, _ = initial_state(scenario, modes=modes, condensed=True)
    level, at_rest = _at_rest(scenario)
    X0 = jnp.asarray(X0, dtype=jnp.result_type(float))
    path = _check_file((level, at_rest), X0, modes)
    try:
        found = json.loads(path.read_text()) if path is not None else None
        w_max, zeta = float(found["w_max_rad_s"]), float(found["zeta"])
    except (OSError, ValueError, KeyError, TypeError):
        found = None
    if found is None:
        w_max, zeta = _highest_frequency(level, at_rest, X0, modes)
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps({"w_max_rad_s": w_max, "zeta": zeta}))
            except OSError:  # a read-only cache: the check just runs again next time
                pass
    limit = zhai_stability_limit(zeta)
    if w_max * dt > limit:
        raise ValueError(
            f"dt = {dt:g} s is past the stability limit of Zhai's scheme for this model: "
            f"the highest frequency is {w_max / (2 * math.pi):.4g} Hz (damping ratio {zeta:.3g}), "
            f"so dt must lie in (0, {limit / w_max:.4g}] s"
        )
    return w_max, zeta, limit / w_max


def _highest_frequency(level, at_rest, X0, modes):
    """(w_max, zeta) of the model linearised at ``X0``: Lanczos, else the dense way."""
    w2, c_top, residual = (float(v) for v in _top_mode(
        level, at_rest, X0, modes=modes, steps=min(LANCZOS_STEPS, int(np.size(X0)))))
    if not residual <= LANCZOS_TOL * abs(w2):  # not converged (or NaN): the dense way
        K, C, m, _ = _linearised(level, at_rest, X0, modes=modes)
        K, C, m = np.asarray(K), np.asarray(C), np.asarray(m)
        s = 1.0 / np.sqrt(m)
        Ks = s[:, None] * K * s[None, :]
        w2, top = _highest_mode(0.5 * (Ks + Ks.T))
        c_top = float(top @ (s[:, None] * C * s[None, :]) @ top)
    w_max = math.sqrt(max(w2, 0.0))
    return w_max, max(c_top / (2.0 * w_max), 0.0)


# The time-step check's Lanczos iteration on the linearised model, inside one program: the
# paper's model (610 states) converges to round-off in 40-60 steps; a track whose top
# Ritz pair still has a residual above LANCZOS_TOL of its eigenvalue after LANCZOS_STEPS
# is checked the dense way (the full Jacobian, then ``_highest_mode``).
LANCZOS_STEPS = 80
LANCZOS_TOL = 1e-8


@functools.partial(jax.jit, static_argnames=("modes", "steps"))
def _top_mode(level, at_rest, X0, *, modes, steps):
    """``(w2, c, residual)``: the highest mode of the model linearised at ``X0`` (the
    symmetric part of M^-1/2 K M^-1/2, as ``check_time_step`` takes it), its damping
    u' M^-1/2 C M^-1/2 u, and the top Ritz pair's residual after ``steps`` Lanczos steps
    with full reorthogonalisation, from a fixed random start.

    Every product with the stiffness is a JVP and its transpose at ``X0``, so no
    Jacobian is formed: some 10 ms for the paper's model against 25 ms for the Jacobians
    and 15 ms for ``_highest_mode`` on them, which a plain ``simulate`` paid every call."""
    model = _model(level, at_rest, modes)
    V0 = jnp.zeros_like(X0)
    m = model.mass_vector()
    root, inv_root = jnp.sqrt(m), 1.0 / jnp.sqrt(m)
    _, stiff = jax.linearize(lambda X: model.accel(X, V0, 0)[0], X0)  # -M^-1 K
    stiff_t = jax.linear_transpose(stiff, X0)

    def product(v):  # the symmetric part of M^-1/2 K M^-1/2, times v
        return -0.5 * (root * stiff(inv_root * v) + inv_root * stiff_t(root * v)[0])

    n = X0.size
    v0 = jax.random.normal(jax.random.PRNGKey(0), (n,), X0.dtype)

    def step(j, carry):
        V, alpha, beta, v = carry
        V = V.at[j].set(v)
        w = product(v)
        alpha = alpha.at[j].set(v @ w)
        for _ in range(2):  # a second pass restores what round-off lost ("twice is enough")
            w = w - V.T @ (V @ w)
        b = jnp.linalg.norm(w)
        # an invariant subspace found (b = 0): the remaining steps add zero rows to T
        v = jnp.where(b > 0.0, w / jnp.where(b > 0.0, b, 1.0), 0.0)
        return V, alpha, beta.at[j].set(b), v

    init = (jnp.zeros((steps, n), X0.dtype), jnp.zeros(steps, X0.dtype),
            jnp.zeros(steps, X0.dtype), v0 / jnp.linalg.norm(v0))
    V, alpha, beta, _ = jax.lax.fori_loop(0, steps, step, init)
    T = jnp.diag(alpha) + jnp.diag(beta[:-1], 1) + jnp.diag(beta[:-1], -1)
    theta, S = jnp.linalg.eigh(T)
    u = V.T @ S[:, -1]
    u = u / jnp.linalg.norm(u)
    _, damp_u = jax.jvp(lambda Vel: model.accel(X0, Vel, 0)[0], (V0,), (inv_root * u,))
    return theta[-1], -(root * u) @ damp_u, jnp.abs(beta[-1] * S[-1, -1])


def _highest_mode(A, tol=1e-13, check_every=10):
    """The largest eigenvalue of the symmetric ``A`` (n, n) and its unit eigenvector.

    Lanczos with full reorthogonalisation from a fixed random start, until the top Ritz
    pair's residual is below ``tol`` of its value: the paper's model (n = 610, its top
    two eigenvalues 2.5 % apart) converges to round-off in 40-60 products with ``A``,
    some 15 ms against 0.1-0.3 s for a full ``eigh``, which a plain ``simulate`` paid on
    every call. At most n steps, where the Krylov space is the whole space.
    """
    n = A.shape[0]
    V = np.zeros((n, n))
    alpha, beta = np.zeros(n), np.zeros(n)
    v = np.random.default_rng(0).standard_normal(n)
    v /= np.linalg.norm(v)
    for j in range(n):
        V[j] = v
        w = A @ v
        alpha[j] = v @ w
        for _ in range(2):  # a second pass restores what round-off lost ("twice is enough")
            w -= V[:j + 1].T @ (V[:j + 1] @ w)
        beta[j] = np.linalg.norm(w)
        last = j == n - 1 or beta[j] <= tol * abs(alpha[j])
        if last or (j + 1) % check_every == 0:
            k = j + 1
            T = np.diag(alpha[:k]) + np.diag(beta[:k - 1], 1) + np.diag(beta[:k - 1], -1)
            theta, S = np.linalg.eigh(T)
            if last or abs(beta[j] * S[-1, -1]) <= tol * abs(theta[-1]):
                u = V[:k].T @ S[:, -1]
                return float(theta[-1]), u / np.linalg.norm(u)
        v = w / beta[j]
    raise AssertionError("unreachable: the last step returns")


def linearised(scenario, X0, *, modes):
    """``K, C, m, B`` of the model linearised at ``X0`` (vehicle standing at x0):
    m x'' + C x' + K x = B r, r (n_wheels,) m an extra rail irregularity under each wheel."""
    level, at_rest = _at_rest(scenario)
    return _linearised(level, at_rest, jnp.asarray(X0, dtype=jnp.result_type(float)),
                       modes=modes)


# Three dense Jacobians, formed once per noise model: XLA's quickest compile (1.5 s where
# its default took 2.5 s, the paper's model) for a run 40 ms slower (70 ms)
@functools.partial(jax.jit, static_argnames=("modes",),
                   compiler_options={"xla_backend_optimization_level": 0})
def _linearised(level, at_rest, X0, *, modes):
    model = _model(level, at_rest, modes)
    V0 = jnp.zeros_like(X0)
    m = model.mass_vector()
    KX = jax.jacfwd(lambda X: model.accel(X, V0, 0)[0])(X0)
    CV = jax.jacfwd(lambda V: model.accel(X0, V, 0)[0])(V0)
    r0 = jnp.zeros(level.vehicle.n_wheels)
    BR = jax.jacfwd(lambda r: model.accel(X0, V0, 0, r)[0])(r0)
    return -m[:, None] * KX, -m[:, None] * CV, m, m[:, None] * BR


