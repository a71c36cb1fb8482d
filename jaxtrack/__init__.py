"""jaxtrack: differentiable vehicle-slab track dynamics over settled subgrade."""

import importlib
import sys
import types
from typing import TYPE_CHECKING

from ._xla import avoid_cpu_scheduler_deadlock

# before anything can start JAX's backend; it imports nothing of JAX's itself
avoid_cpu_scheduler_deadlock()

# The public names load their modules (and JAX) on first use, not on `import jaxtrack`: the
# command line's `--help` and its argument errors answer without importing JAX (~1 s).
_MODULES = {
    "ExactContact": "contact",
    "SmoothContact": "contact",
    "DynamicResult": "dynamics",
    "check_time_step": "stability",
    "simulate": "dynamics",
    "RESULTS": "fixed_point",
    "Experiment": "inference.experiment",
    "FitResult": "inference.fitting",
    "fit": "inference.fitting",
    "synthesize": "inference.experiment",
    "Irregularity": "irregularity",
    "IrregularitySum": "irregularity",
    "sample_irregularity": "irregularity",
    "LineResult": "line",
    "simulate_line": "line",
    "synthesize_line": "line",
    "ModeCounts": "modal",
    "Motion": "motion",
    "smooth_motion": "motion",
    "NoiseModel": "inference.noise",
    "CosineProfile": "inference.profiles",
    "FreeProfile": "inference.profiles",
    "Filter": "acquisition",
    "RecordMetadata": "metadata",
    "read_metadata": "metadata",
    "Record": "record",
    "read_record": "record",
    "write_record": "record",
    "ScanResult": "inference.scan",
    "scan": "inference.scan",
    "PassesScanResult": "inference.scan",
    "scan_passes": "inference.scan",
    "Scenario": "scenario",
    "CosineSettlement": "settlement",
    "FreeFormSettlement": "settlement",
    "SettlementSum": "settlement",
    "UniformSettlement": "settlement",
    "StaticResult": "static",
    "base_deflection_at": "static",
    "rail_deflection_at": "static",
    "solve_static": "static",
    "SweepResult": "sweep",
    "settlement_limits": "sweep",
    "sweep": "sweep",
    "AbstractTrack": "track",
    "TRACKS": "track",
    "Track": "track",
    "track_preset": "track",
    "VEHICLES": "vehicle",
    "AbstractVehicle": "vehicle",
    "FlexibleVehicle": "vehicle",
    "Train": "vehicle",
    "Vehicle": "vehicle",
    "vehicle_preset": "vehicle",
    "Hertz": "wheelrail",
}
_SUBMODULES = ("metrics", "ride")  # jt.metrics, jt.ride

if TYPE_CHECKING:  # what static tools (type checkers, the docs' reference) read
    from . import metrics, ride  # noqa: F401  (modules: jt.metrics, jt.ride)
    from .acquisition import Filter
    from .contact import ExactContact, SmoothContact
    from .dynamics import DynamicResult, simulate
    from .fixed_point import RESULTS
    from .inference.experiment import Experiment, synthesize
    from .inference.fitting import FitResult, fit
    from .inference.noise import NoiseModel
    from .inference.profiles import CosineProfile, FreeProfile
    from .inference.scan import PassesScanResult, ScanResult, scan, scan_passes
    from .irregularity import Irregularity, IrregularitySum, sample_irregularity
    from .line import LineResult, simulate_line, synthesize_line
    from .metadata import RecordMetadata, read_metadata
    from .modal import ModeCounts
    from .motion import Motion, smooth_motion
    from .record import Record, read_record, write_record
    from .scenario import Scenario
    from .settlement import (
        CosineSettlement,
        FreeFormSettlement,
        SettlementSum,
        UniformSettlement,
    )
    from .stability import check_time_step
    from .static import StaticResult, base_deflection_at, rail_deflection_at, solve_static
    from .sweep import SweepResult, settlement_limits, sweep
    from .track import TRACKS, AbstractTrack, Track, track_preset
    from .vehicle import VEHICLES, AbstractVehicle, FlexibleVehicle, Train, Vehicle, vehicle_preset
    from .wheelrail import Hertz


def __getattr__(name):
    if name in _MODULES:
        value = getattr(importlib.import_module(f".{_MODULES[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # found once
    return value


def __dir__():
    return sorted(set(globals()) | set(_MODULES) | set(_SUBMODULES))


class _Package(types.ModuleType):
    """The package, whose function ``sweep`` keeps its name when its module of the same
    name is imported (Python sets an imported submodule as an attribute of its package;
    ``importlib.import_module("jaxtrack.sweep")`` is the module)."""

    def __setattr__(self, name, value):
        if isinstance(value, types.ModuleType) and _MODULES.get(name) == name:
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


__all__ = [
    "CosineProfile",
    "CosineSettlement",
    "Experiment",
    "FitResult",
    "Filter",
    "FreeProfile",
    "Motion",
    "Record",
    "RecordMetadata",
    "fit",
    "read_metadata",
    "read_record",
    "smooth_motion",
    "synthesize",
    "write_record",
    "LineResult",
    "ScanResult",
    "scan",
    "PassesScanResult",
    "scan_passes",
    "simulate_line",
    "synthesize_line",
    "DynamicResult",
    "Hertz",
    "Irregularity",
    "IrregularitySum",
    "RESULTS",
    "Scenario",
    "ModeCounts",
    "NoiseModel",
    "check_time_step",
    "sample_irregularity",
    "simulate",
    "ExactContact",
    "FreeFormSettlement",
    "SettlementSum",
    "SmoothContact",
    "StaticResult",
    "SweepResult",
    "AbstractTrack",
    "TRACKS",
    "Track",
    "track_preset",
    "UniformSettlement",
    "AbstractVehicle",
    "FlexibleVehicle",
    "Train",
    "VEHICLES",
    "Vehicle",
    "vehicle_preset",
    "base_deflection_at",
    "rail_deflection_at",
    "settlement_limits",
    "solve_static",
    "sweep",
]
