"""Type aliases for the annotations of the public API, in the manner of diffrax's
``_custom_types.py``. Annotations are documentation here: nothing checks them at run time.

Array shapes are written with jaxtyping: ``Float[Array, "nt n_wheels"]`` is a float
array of shape (nt, n_wheels); the same name is the same size within one signature or
class, ``*name`` stands for any number of axes (none included), ``""`` for a 0-d array
and a lone name takes a leading space (``" n"``), as jaxtyping writes it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import PRNGKeyArray

__all__ = ["ArrayLike", "KeyLike", "PathLike", "Profile", "RealArrayLike", "RealScalarLike"]

# a real scalar: a Python number or a 0-d array, possibly traced (under jit, grad, vmap)
RealScalarLike = float | int | jax.Array | np.ndarray | np.generic
# anything jnp.asarray takes as a real array: an array, a scalar or a sequence of scalars
RealArrayLike = ArrayLike | Sequence[RealScalarLike]
# a JAX PRNG key: jax.random.key(seed), or a legacy jax.random.PRNGKey(seed) (uint32)
KeyLike = PRNGKeyArray
# a file's path: a string or a pathlib.Path
PathLike = str | os.PathLike
# a profile along the track, x (m) -> z (m, positive downward), elementwise: a settlement,
# a rail irregularity
Profile = Callable[[jax.Array], jax.Array]
