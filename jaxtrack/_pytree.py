"""Frozen dataclasses as JAX pytrees, and input checks that name the parameter.

Fields marked ``static()`` are pytree metadata (counts, shapes, geometry that
fixes array sizes); every other field is a leaf, so ``jit``, ``vmap`` and
``grad`` see the physical values and nothing else.

Checks: ``check_range`` raises ``ValueError`` at once for concrete values. A
traced value (under ``jit``, ``vmap``, ``grad``) cannot be checked then; the
public solvers pass their parameter pytrees through ``enforce``, which runs
every ``__post_init__`` check again on the tracers and ties each failed
condition to its leaf with ``equinox.error_if``: the
program raises at run time, with the parameter's name and allowed range,
under ``jit`` and ``vmap`` alike (``vmap``: if any case is invalid).
"""

from __future__ import annotations

import contextvars
import dataclasses
import functools
import math
import re

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["pytree_dataclass", "static", "enforce", "readable_errors"]

# set by enforce(): where check_range records the checks it cannot make on tracers
_DEFERRED = contextvars.ContextVar("jaxtrack_deferred_checks", default=None)


def static(default=dataclasses.MISSING, **kwargs):
    """A dataclass field that is pytree metadata rather than a leaf."""
    return dataclasses.field(default=default, metadata={"static": True}, **kwargs)


def pytree_dataclass(cls):
    """Freeze ``cls`` as a dataclass and register it with ``jax.tree_util``.

    Unflattening rebuilds an instance without ``__init__``: what a transform
    returns (a vmapped result, say) is not re-checked; inputs are checked when
    they are built (concrete) or by ``enforce`` (traced).
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    meta = tuple(f.name for f in fields if f.metadata.get("static", False))
    data = tuple(f.name for f in fields if not f.metadata.get("static", False))
    keys = tuple(jax.tree_util.GetAttrKey(n) for n in data)

    def flatten_with_keys(obj):
        return [(k, getattr(obj, n)) for k, n in zip(keys, data)], tuple(getattr(obj, n)
                                                                          for n in meta)

    def flatten(obj):
        return [getattr(obj, n) for n in data], tuple(getattr(obj, n) for n in meta)

    def unflatten(aux, children):
        obj = object.__new__(cls)
        for name, value in zip(data, children):
            object.__setattr__(obj, name, value)
        for name, value in zip(meta, aux):
            object.__setattr__(obj, name, value)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    cls._jaxtrack_pytree = True
    return cls


def _run_checks(obj) -> None:
    """Call every ``__post_init__`` in a tree of pytree dataclasses (and tuples of them)."""
    if getattr(type(obj), "_jaxtrack_pytree", False):
        post = getattr(obj, "__post_init__", None)
        if post is not None:
            post()
        for f in dataclasses.fields(obj):
            _run_checks(getattr(obj, f.name))
    elif isinstance(obj, (tuple, list)):
        for item in obj:
            _run_checks(item)


def concrete_value(value):
    """``value`` as a numpy array when it is a concrete number, else ``None`` (tracers,
    and the placeholder objects some JAX internals build pytrees with)."""
    if isinstance(value, jax.core.Tracer):
        return None
    if isinstance(value, (bool, int, float, np.ndarray, np.generic, jax.Array)):
        return np.asarray(value)
    return None


def _defer(value, bad, message):
    deferred = _DEFERRED.get()
    if deferred is not None and isinstance(value, jax.core.Tracer):
        deferred.append((value, bad, message))


def enforce(*trees, throw: bool = True, also=None):
    """``trees`` with every traced parameter tied to its range check; and a validity flag.

    ``throw=True``: a failed check raises at run time (``equinox.error_if``).
    ``throw=False``: nothing raises; the returned flag (a traced bool, ``True``
    when nothing is traced) says whether every check passed. Concrete values
    were already checked when their objects were built. ``also()`` runs more
    checks (on plain leaves of ``trees``, such as a speed) the same way.
    """
    deferred = []
    token = _DEFERRED.set(deferred)
    try:
        # the checks of every object, which now record the conditions on tracers
        for t in trees:
            _run_checks(t)
        if also is not None:
            also()
    finally:
        _DEFERRED.reset(token)
    ok = jnp.asarray(True)
    if not deferred:
        return (*trees, ok)
    if not throw:
        for value, bad, _ in deferred:
            ok = ok & ~jnp.any(bad(value))
        return (*trees, ok)
    import equinox as eqx  # only when something is traced: it is slow to import

    checked = {}
    for value, bad, message in deferred:
        current = checked.get(id(value), value)
        checked[id(value)] = eqx.error_if(current, jnp.any(bad(value)), message)
    out = [jax.tree_util.tree_map(lambda x: checked.get(id(x), x), t) for t in trees]
    return (*out, ok)


_RUNTIME_MESSAGE = re.compile(r"EquinoxRuntimeError: (.+)")


def readable_errors(fn):
    """``fn`` with a failed run-time check re-raised as ``ValueError(its message)``.

    Where ``fn``'s own compiled pieces run (a plain call, or under ``vmap``, which
    runs them at once), equinox's error arrives as a runtime error whose text opens
    with JAX's and equinox's own lines; the parameter's name and range come first
    here. Under a caller's ``jit`` the program runs after ``fn`` has returned, so
    what the caller sees is JAX's error, with the same message in its text.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception as err:  # equinox's and JAX's runtime errors share no public base
            found = _RUNTIME_MESSAGE.search(str(err))
            if found is None or isinstance(err, ValueError):
                raise
            raise ValueError(found.group(1).strip()) from err

    return wrapper


def check_finite(name: str, value, unit: str = "") -> None:
    arr = concrete_value(value)
    if arr is None:
        _defer(value, lambda v: ~jnp.isfinite(v), f"{name} must be finite{_u(unit)}")
        return
    if arr.size and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite{_u(unit)}; got {_show(arr)}")


def check_range(
    name: str,
    value,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
) -> None:
    """Raise ``ValueError`` naming ``name`` unless every element lies in the range."""
    left = "(" if lo_open or lo == -math.inf else "["
    right = ")" if hi_open or hi == math.inf else "]"
    allowed = f"{name} must lie in {left}{lo:g}, {hi:g}{right}{_u(unit)}"
    arr = concrete_value(value)
    if arr is None:
        _defer(value, lambda v: ~jnp.isfinite(v) | ((v <= lo) if lo_open else (v < lo))
               | ((v >= hi) if hi_open else (v > hi)), allowed)
        return
    if arr.size == 0:
        return
    check_finite(name, arr, unit)
    bad_lo = np.any(arr <= lo) if lo_open else np.any(arr < lo)
    bad_hi = np.any(arr >= hi) if hi_open else np.any(arr > hi)
    if bad_lo or bad_hi:
        raise ValueError(f"{allowed}; got {_show(arr)}")


def check_positive(name: str, value, unit: str = "") -> None:
    check_range(name, value, 0.0, lo_open=True, unit=unit)


def _u(unit: str) -> str:
    return f" {unit}" if unit else ""


def _show(arr: np.ndarray) -> str:
    if arr.ndim == 0:
        return f"{arr.item():g}"
    return np.array2string(arr.ravel()[:6], precision=4) + (" ..." if arr.size > 6 else "")
