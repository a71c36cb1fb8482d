"""The ``jaxtrack`` command line. Units at this edge: mm, kN, km/h, named in the output."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

from .model_commands import run_args, static_args, sweep_args
from .options import NOT_CONVERGED, parse_grid, report_results
from .record_commands import fit_args, scan_args, synth_args
from .runtime import (
    CACHE_ENV,
    MIN_MAP_COUNT,
    check_map_limit,
    compilation_cache_dir,
    enable_compilation_cache,
    enable_x64,
)

# The library (and with it JAX, ~1 s) is imported inside the functions, for the one command
# that runs: `jaxtrack --help` and an unknown command answer without it.

__all__ = ["main", "console", "CACHE_ENV", "MIN_MAP_COUNT", "NOT_CONVERGED", "compilation_cache_dir",
           "check_map_limit", "parse_grid", "report_results"]

_COMMANDS = {
    "static": ("stage 1: the track settled under its own weight", static_args),
    "run": ("the paper's example: static stage, then both dynamic cases", run_args),
    "sweep": ("grid of runs over amplitude x wavelength (x speed)", sweep_args),
    "synth": ("a synthetic car-body acceleration record (twin experiments)", synth_args),
    "fit": ("fit a settlement profile to a measured acceleration record", fit_args),
    "scan": ("find and size every settlement in a long record", scan_args),
}


_DRAWN_BESIDE = ("static", "run", "sweep")


def main(argv=None, *, background_figures: bool = False) -> int:
    """Run one command; its exit status. ``background_figures``: draw the figures in a
    worker process beside the command's own work (``console`` does, for a whole process)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="jaxtrack", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (summary, add_options) in _COMMANDS.items():
        p = sub.add_parser(name, help=summary)
        if argv and argv[0] == name:  # only the command that runs imports the library
            add_options(p)
    args = parser.parse_args(argv)
    # which options the command line gave (not their defaults): a record's sidecar may state
    # them too, and a disagreement is refused rather than either silently winning
    chosen = sub.choices[args.command]
    args.given = frozenset(
        a.dest for a in chosen._actions
        if any(arg == o or arg.startswith(o + "=") for o in a.option_strings for arg in argv))
    check_map_limit()
    enable_x64()
    enable_compilation_cache()
    from .figures import Figures

    try:
        # a worker only where there are figures to draw beside the command's work (fit and
        # scan draw theirs at the end, from their results)
        with Figures(background_figures and args.command in _DRAWN_BESIDE) as args.figures:
            return args.func(args)
    except (ValueError, FloatingPointError) as err:
        print(f"jaxtrack: error: {err}", file=sys.stderr)
        return 2


def console() -> NoReturn:
    """The ``jaxtrack`` program: ``main`` with its figures in a worker process, then an exit
    without the interpreter's teardown (0.2-0.7 s of releasing JAX's and XLA's objects
    one by one, measured on the paper run; every file is written and closed by then)."""
    import os

    code = main(background_figures=True)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)



