"""Frozen dataclasses as JAX pytrees, and input checks that name the parameter.

Fields marked ``static()`` are pytree metadata (counts, shapes, geometry that
fixes array sizes); every other field is a leaf, so ``jit``, ``vmap`` and
``grad`` see the physical values and nothing else.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

__all__ = ["pytree_dataclass", "static"]


def static(default=dataclasses.MISSING, **kwargs):
    """A dataclass field that is pytree metadata rather than a leaf."""
    return dataclasses.field(default=default, metadata={"static": True}, **kwargs)


def pytree_dataclass(cls):
    """Freeze ``cls`` as a dataclass and register it with ``jax.tree_util``."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


def _concrete(value):
    """``value`` as a numpy array when it is a concrete number, else ``None``.

    Pytree unflattening re-runs ``__post_init__`` on tracers and on JAX's
    placeholder objects; those cannot (and need not) be checked.
    """
    if isinstance(value, jax.core.Tracer):
        return None
    if isinstance(value, (bool, int, float, np.ndarray, np.generic, jax.Array)):
        return np.asarray(value)
    return None


def check_finite(name: str, value, unit: str = "") -> None:
    arr = _concrete(value)
    if arr is not None and arr.size and not np.all(np.isfinite(arr)):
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
    arr = _concrete(value)
    if arr is None or arr.size == 0:
        return
    check_finite(name, arr, unit)
    bad_lo = np.any(arr <= lo) if lo_open else np.any(arr < lo)
    bad_hi = np.any(arr >= hi) if hi_open else np.any(arr > hi)
    if bad_lo or bad_hi:
        left = "(" if lo_open or lo == -math.inf else "["
        right = ")" if hi_open or hi == math.inf else "]"
        raise ValueError(
            f"{name} must lie in {left}{lo:g}, {hi:g}{right}{_u(unit)}; got {_show(arr)}"
        )


def check_positive(name: str, value, unit: str = "") -> None:
    check_range(name, value, 0.0, lo_open=True, unit=unit)


def _u(unit: str) -> str:
    return f" {unit}" if unit else ""


def _show(arr: np.ndarray) -> str:
    if arr.ndim == 0:
        return f"{arr.item():g}"
    return np.array2string(arr.ravel()[:6], precision=4) + (" ..." if arr.size > 6 else "")
