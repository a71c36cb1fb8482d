"""What XLA's CPU runtime asks of us: a deadlock workaround, slices for regular indices, and
a maximum whose derivative survives XLA's fusion.

The deadlock workaround is applied before JAX starts its backend.

With jaxlib 0.10 on CPU, vmapped batches of this model (static solve with its
while loops and LAPACK calls, then the integrator) hang at random on a later
execution of the same executable: no CPU use, never returns (reproduced 4 of 4
times at batch 4; tests/test_sweep.py keeps a regression case). XLA's
concurrency-optimised scheduler is the trigger: with it off, 16 of 16 runs
finished, and the default run's speed is unchanged (0.66 s both ways).

The flag can only take effect before the backend initialises, so it is added to
XLA_FLAGS when jaxtrack is imported, unless the user already chose a value. If
the backend is already running, we warn instead of silently doing nothing.
"""

from __future__ import annotations

import os
import sys
import warnings

import numpy as np

FLAG = "xla_cpu_enable_concurrency_optimized_scheduler"


def avoid_cpu_scheduler_deadlock() -> None:
    flags = os.environ.get("XLA_FLAGS", "")
    if FLAG in flags:
        return
    bridge = sys.modules.get("jax._src.xla_bridge")  # not imported: no backend yet
    if bridge is not None and bridge.backends_are_initialized():
        warnings.warn(
            f"jaxtrack: JAX's backend started before jaxtrack was imported, so --{FLAG}=false "
            "could not be set; batched runs (sweep) may hang on CPU. Import jaxtrack first or "
            f"set XLA_FLAGS=--{FLAG}=false.",
            RuntimeWarning,
            stacklevel=3,
        )
        return
    os.environ["XLA_FLAGS"] = f"{flags} --{FLAG}=false".strip()


def as_slice(idx):
    """A regular index array as a slice (a cheap strided view inside a scan), else the array."""
    if idx.size > 1:
        step = idx[1] - idx[0]
        if step > 0 and np.array_equal(idx, idx[0] + step * np.arange(idx.size)):
            return slice(int(idx[0]), int(idx[-1]) + 1, int(step))
    return idx


def peak(x):
    """The largest element of ``x``, differentiated as that element (a one-hot cotangent).

    ``jnp.max``'s derivative divides by the number of elements equal to the maximum. Where
    XLA fuses the operand's computation (a step's spring forces) into both the reduction and
    that comparison, the two copies may round differently; then no element equals the
    maximum and the derivative is 0 / 0 = NaN, even for a zero cotangent, so a gradient of
    anything through the integrator is NaN. It happened at LLVM's optimisation level 0 (the
    suite's); the element at ``argmax`` is the same value and needs no comparison.
    """
    import jax.numpy as jnp  # here: importing jaxtrack imports nothing of JAX's

    flat = jnp.ravel(x)
    return flat[jnp.argmax(flat)]
