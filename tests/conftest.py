import os

# One BLAS thread per worker: the xdist workers already fill the cores, and OpenBLAS's own
# threads spinning beside XLA's made the suite take half as long again. This must precede the
# first numpy import, hence `-p no:jaxtyping` in the pytest options (that plugin imports numpy).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

# The suite is bound by compilation (some 3 500 programs, most of its time). At LLVM's
# optimisation level 0 XLA compiles them in about half the time and runs them at about half
# the speed (test_dynamics: 42 -> 24 s compiling; a paper-resolution run 0.55 -> 1.0 s); the
# results agree with the default's to round-off (1e-11 relative on the paper's run), so every
# check means what it meant. Benchmarks, notebooks as committed, users and the tests marked
# ``optimised`` (below) run at XLA's default; JAXTRACK_TEST_XLA_OPT=default runs the suite
# there too. Set before anything starts XLA's backend, and inherited by the suite's
# subprocesses (notebook kernels, CLI runs).
if os.environ.get("JAXTRACK_TEST_XLA_OPT", "0") != "default" and \
        "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               " --xla_backend_optimization_level=0").strip()
# One thread of XLA's own per process, as one of BLAS's: the workers fill the cores, and a
# run's threads beside the other worker's (or a notebook kernel's) only take turns.
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               " --xla_cpu_multi_thread_eigen=false").strip()

import json  # noqa: E402
import pathlib  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

# Tests run in float64, as the CLI and notebooks do; the library itself never flips this.
jax.config.update("jax_enable_x64", True)

# The CLI turns JAX's persistent compilation cache on for the whole process; called in-process
# by the tests it would stay on for every later test of that worker, serialising each program
# (one worker segfaulted inside the cache write). The cache's own test sets the variable itself.
os.environ["JAXTRACK_CACHE_DIR"] = "off"


# What each test file costs in compiled programs, summed over the xdist workers and printed at
# the end of the run: a test's time is mostly the XLA programs it compiles, so a change that
# adds programs shows here first. Each compiled program also keeps memory mappings of its
# machine code for as long as JAX caches it (some 1 000 for a fit's Jacobian); a process that
# reaches the kernel's vm.max_map_count dies inside XLA's compiler ("LLVM compilation error:
# Cannot allocate memory", then SIGSEGV: benchmarks/bench_map_count.py, docs/benchmarks.md).
# A worker runs many files, so past MAP_GUARD of the limit it drops JAX's caches before it
# starts another file (within a file, tests share their module's programs: dropping them after
# every test once past 40 % made one run compile 2 590 s instead of ~1 600).
_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
_compiled = {"n": 0, "s": 0.0}
MAP_GUARD = 0.5


def _on_event(event, duration, **_):
    if event == _COMPILE_EVENT:
        _compiled["n"] += 1
        _compiled["s"] += duration


jax.monitoring.register_event_duration_secs_listener(_on_event)


def _map_count():
    try:
        with open("/proc/self/maps") as fh:
            return sum(1 for _ in fh)
    except OSError:  # not Linux
        return 0


def _map_limit():
    try:
        with open("/proc/sys/vm/max_map_count") as fh:
            return int(fh.read())
    except (OSError, ValueError):
        return 0


_LIMIT = _map_limit()
_START = pytest.StashKey[tuple]()


# A test marked ``optimised`` runs many times what it compiles: the free-form scan's fits
# evaluate a Jacobian of some 30 columns over a window a dozen times, and at level 0 its scan
# took 1.66x as long as at XLA's default (211 s against 127 s alone, 2 cores; synth-then-scan
# 173 / 137 s, the two-pass fit 166 / 125 s, the two-bump free-form fit 84 / 62 s) while its
# compile-bound neighbours take half as long (the two-channel fit: 97 s either way). It runs
# in a pytest process of its own at XLA's default, whose outcome is the test's; its
# compilations are added to this worker's counts.
_CHILD = "JAXTRACK_TEST_CHILD"


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    if pyfuncitem.get_closest_marker("optimised") is None or os.environ.get(_CHILD):
        return None
    report = pathlib.Path(tempfile.gettempdir()) / f"jaxtrack-test-child-{os.getpid()}.json"
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split()
                     if "xla_backend_optimization_level" not in f)
    env = {**os.environ, _CHILD: str(report), "JAXTRACK_TEST_XLA_OPT": "default",
           "XLA_FLAGS": flags}
    root = pyfuncitem.config.rootpath
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:xdist", "-p",
                          "no:cacheprovider", "-o", "addopts=-p no:jaxtyping",
                          pyfuncitem.nodeid], cwd=root, env=env, capture_output=True,
                         text=True)
    try:
        child = json.loads(report.read_text())
        report.unlink()
        _compiled["n"] += child["n"]
        _compiled["s"] += child["s"]
    except (OSError, ValueError, KeyError):
        pass
    if run.returncode != 0:
        pytest.fail(f"in its own process at XLA's default optimisation (exit {run.returncode}):"
                    f"\n{run.stdout[-12000:]}\n{run.stderr[-4000:]}", pytrace=False)
    return True


def pytest_sessionfinish(session):
    if os.environ.get(_CHILD):
        with open(os.environ[_CHILD], "w") as fh:
            json.dump({"n": _compiled["n"], "s": _compiled["s"]}, fh)


# The files that take longest, longest first (seconds of a clean-clone run at the level-0
# compile, 2 cores: the notebooks ~470, the free-form scan ~190 (alone) with one GLS round, the
# other scans ~300, the repeated passes' scan ~170, the inverse solver's ~400, the
# gradients' ~300, the channels' and the passes' ~200 each, ...). The xdist workers take whole files in collection order
# (--no-loadscope-reorder; xdist's own order, by the number of tests, started the notebooks
# and the scans last, and one worker ran them alone while the other idled): the longest
# first, so that the short ones even out the end.
HEAVY_FIRST = ("test_notebooks.py", "test_inverse.py", "test_scan_free_form.py",
               "test_scan.py", "test_scan_passes.py", "test_bootstrap.py", "test_directions.py",
               "test_gradients.py", "test_channels.py",
               "test_noise.py", "test_passes.py", "test_scenario.py", "test_cli.py",
               "test_sweep.py", "test_dynamics.py", "test_line.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files keep theirs


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    item.stash[_START] = (_compiled["n"], _compiled["s"])


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    if call.when == "teardown" and _START in item.stash:  # before the report copies them
        n0, s0 = item.stash[_START]
        item.user_properties.append(("xla", (_compiled["n"] - n0, _compiled["s"] - s0,
                                             _map_count())))
    yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    yield
    another_file = nextitem is None or nextitem.path != item.path
    if _LIMIT and another_file and _map_count() > MAP_GUARD * _LIMIT:
        import gc

        jax.clear_caches()
        gc.collect()


_per_file: dict[str, list] = {}
_seconds: dict[str, float] = {}


def pytest_runtest_logreport(report):
    _seconds[report.nodeid] = _seconds.get(report.nodeid, 0.0) + report.duration
    if report.when != "teardown":
        return
    for key, value in report.user_properties:
        if key == "xla":
            n, s, maps = value
            row = _per_file.setdefault(report.nodeid.split("::")[0], [0, 0.0, 0])
            row[0] += n
            row[1] += s
            row[2] = max(row[2], maps)


def pytest_terminal_summary(terminalreporter):
    if not _per_file:
        return
    tr = terminalreporter
    tr.section("XLA compilations per test file")
    tr.line(f"{'file':40s} {'programs':>9s} {'compile s':>10s} {'peak maps':>10s}")
    for name, (n, s, maps) in sorted(_per_file.items(), key=lambda kv: -kv[1][1]):
        tr.line(f"{name:40s} {n:9d} {s:10.1f} {maps:10d}")
    total_n = sum(r[0] for r in _per_file.values())
    total_s = sum(r[1] for r in _per_file.values())
    tr.line(f"{'total':40s} {total_n:9d} {total_s:10.1f}   (vm.max_map_count {_LIMIT})")
    tr.section("slowest tests (setup + call + teardown, s)")
    for nodeid, sec in sorted(_seconds.items(), key=lambda kv: -kv[1])[:15]:
        tr.line(f"{sec:8.1f}  {nodeid}")
