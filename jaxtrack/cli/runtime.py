"""The command line's process set-up: float64, the persistent compilation cache, the
kernel's memory-mapping limit."""

from __future__ import annotations

import pathlib
import sys


def enable_x64():
    import jax

    jax.config.update("jax_enable_x64", True)


CACHE_ENV = "JAXTRACK_CACHE_DIR"


def compilation_cache_dir() -> pathlib.Path | None:
    """Where the CLI keeps JAX's persistent compilation cache (None: off).

    ``$JAXTRACK_CACHE_DIR`` if set (an empty value or ``off`` turns the cache
    off), else ``$XDG_CACHE_HOME/jaxtrack/xla``, else ``~/.cache/jaxtrack/xla``.
    The cache holds compiled programs keyed by their exact computation and the
    JAX/XLA version, and the time-step checks' results (``time-step-*.json``, keyed
    by the model and jaxtrack's source; JAX's own size limit never removes them),
    so deleting it at any time is safe: the next call compiles and checks again.
    """
    import os

    given = os.environ.get(CACHE_ENV)
    if given is not None:
        return None if given.strip().lower() in ("", "off", "0", "none") else pathlib.Path(given)
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "jaxtrack" / "xla"


def enable_compilation_cache():
    """A second call with the same model loads its compiled programs instead of compiling."""
    import jax

    where = compilation_cache_dir()
    if where is None:
        return
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # a read-only home: run without the cache rather than fail
        print(f"jaxtrack: compilation cache off ({where}: {err.strerror})", file=sys.stderr)
        return
    jax.config.update("jax_compilation_cache_dir", str(where))
    # every program: the model's small ones (static solve, initial state) compile in well
    # under JAX's default 1 s threshold, and together they are much of a call's start-up;
    # a threshold would also make what is stored depend on the machine's load
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # and the time-step checks' results, in files JAX's cache leaves alone (not "*-cache")
    from ..stability import remember_checks

    remember_checks(where)


# Memory mappings a command may need: XLA's CPU compiler keeps each compiled program's
# machine code in mappings of its own (~1 000 for a fit's Jacobian program); a scan of a
# 1 km record with three detections peaked at 13 300 at paper resolution (docs/benchmarks.md). A process at
# the kernel's vm.max_map_count dies inside the compiler (SIGSEGV).
MIN_MAP_COUNT = 32768


def check_map_limit(path="/proc/sys/vm/max_map_count"):
    """Warn, naming the fix, where the host's mapping limit is below what a command may need."""
    try:
        with open(path) as fh:
            limit = int(fh.read())
    except (OSError, ValueError):  # not Linux, or not readable: nothing to say
        return
    if limit < MIN_MAP_COUNT:
        print(f"jaxtrack: warning: vm.max_map_count is {limit}; a long scan or fit may need "
              f"{MIN_MAP_COUNT} memory mappings or more, and a process that reaches the limit "
              "crashes inside XLA's compiler. Raise it: sudo sysctl -w "
              f"vm.max_map_count={4 * MIN_MAP_COUNT}", file=sys.stderr)


