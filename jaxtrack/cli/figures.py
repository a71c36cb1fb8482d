"""The command line's figures, drawn beside the command's own work when it runs as a process.

Matplotlib spends ~0.3 s on each of the paper run's five figures (text layout, ticks, PNG
encoding: not the data), 1.6 s of a 7 s call, and the command does nothing else meanwhile.
Run as a process (``jaxtrack ...``, ``python -m jaxtrack.cli``), a command hands each figure
to one worker process as soon as its data exist: the static figures are drawn while the
dynamic runs compute, on the second core. In-process calls of ``main`` (tests, notebooks)
draw each figure where it is asked for, as before: a worker would cost a Python and JAX
start-up per call.
"""

from __future__ import annotations

import atexit
import concurrent.futures
import multiprocessing
import os
import threading

__all__ = ["Figures"]


def _start_worker():
    # the command waits for its worker to end: when it does, skip the interpreter's
    # teardown of JAX and matplotlib (0.5-1 s, measured), as the command itself does.
    # Registered first, run last of the worker's exit handlers.
    atexit.register(os._exit, 0)
    # a command killed outright (a signal, the kernel's OOM killer, a crash in XLA) never
    # tells its worker, which would wait for work forever holding the command's stdout
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=lambda: (parent.join(), os._exit(1)), daemon=True).start()
    import jax

    # the worker draws: on a GPU host it must not open a second device client
    jax.config.update("jax_platforms", "cpu")
    # the worker reads the command's float64 results, and a figure may evaluate the model
    # (the rail's deflection between nodes): float64 and the compilation cache, as the CLI
    from .runtime import enable_compilation_cache, enable_x64

    enable_x64()
    enable_compilation_cache()
    from .. import plotting  # noqa: F401 (imported while the command starts up)


def _draw(name, args):
    from .. import plotting

    getattr(plotting, name)(*args)


class Figures:
    """Draws ``jaxtrack.plotting`` figures, in a worker process (``background``) or at once.

    ``draw(name, *args)`` asks for ``plotting.<name>(*args)``; ``close()`` waits for every
    figure and raises the first error a figure met (in the worker: a ``RuntimeError``
    naming the figure). As a context manager it closes on exit
    (a worker's figures are waited for even when the command failed, so that the worker
    does not outlive it).
    """

    def __init__(self, background: bool = False):
        self._jobs = []
        self._pool = None
        if background:
            # spawn, not fork: the command's process runs XLA's threads, which a fork copies
            # mid-flight
            self._pool = concurrent.futures.ProcessPoolExecutor(
                1, mp_context=multiprocessing.get_context("spawn"), initializer=_start_worker)
            # started now, so that it imports beside the command
            self._jobs.append(("(the worker's start)", self._pool.submit(int)))

    def draw(self, name: str, *args):
        if self._pool is None:
            _draw(name, args)
            return
        import jax
        import numpy as np

        # plain numpy arrays across the pipe: the worker holds no device buffers
        args = jax.tree.map(lambda v: np.asarray(v) if isinstance(v, jax.Array) else v, args)
        self._jobs.append((name, self._pool.submit(_draw, name, args)))

    def close(self):
        jobs, self._jobs = self._jobs, []
        try:
            for name, job in jobs:
                try:
                    job.result()
                except Exception as err:
                    raise RuntimeError(f"the figure {name} failed in the figures' worker "
                                       f"process: {type(err).__name__}: {err}") from err
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
                self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
