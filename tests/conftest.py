import os

# One BLAS thread per worker: the xdist workers already fill the cores, and OpenBLAS's own
# threads spinning beside XLA's made the suite take half as long again. This must precede the
# first numpy import, hence `-p no:jaxtyping` in the pytest options (that plugin imports numpy).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import jax  # noqa: E402
import pytest  # noqa: E402

# Tests run in float64, as the CLI and notebooks do; the library itself never flips this.
jax.config.update("jax_enable_x64", True)

# The CLI turns JAX's persistent compilation cache on for the whole process; called in-process
# by the tests it would stay on for every later test of that worker, serialising each program
# (one worker segfaulted inside the cache write). The cache's own test sets the variable itself.
os.environ["JAXTRACK_CACHE_DIR"] = "off"


# XLA's CPU compiler (jaxlib 0.10) has crashed an xdist worker with a segfault inside
# `backend_compile_and_load` in about one full run in three, each time in a different test and
# never when that test was rerun alone. The loadfile scheduler already puts the unfinished rest of
# the crashed file back in the queue, the crashed test included, so it runs again on a fresh
# worker. A first crash of a test is reported as a rerun (listed at the end, so it is never
# silent); a second crash of the same test fails the run, as does any ordinary failure.
_crashes: dict[str, int] = {}


@pytest.hookimpl(optionalhook=True)
def pytest_handlecrashitem(crashitem, report, sched):
    _crashes[crashitem] = _crashes.get(crashitem, 0) + 1
    if _crashes[crashitem] == 1:
        report.outcome = "rerun"


def pytest_report_teststatus(report, config):
    if report.outcome == "rerun":
        return "rerun", "R", ("RERUN", {"yellow": True})
    return None


def pytest_terminal_summary(terminalreporter):
    if _crashes:
        terminalreporter.section("worker crashes (the test ran again on a fresh worker)")
        for nodeid, n in _crashes.items():
            terminalreporter.line(f"{nodeid}: crashed {n}x")
