"""jaxtrack: differentiable vehicle-slab track dynamics over settled subgrade."""

from . import metrics, ride  # noqa: F401  (modules: jt.metrics, jt.ride)
from ._xla import avoid_cpu_scheduler_deadlock
from .contact import ExactContact, SmoothContact
from .dynamics import DynamicResult, check_time_step, simulate
from .fixed_point import RESULTS
from .inverse import Experiment, FitResult, fit, synthesize
from .irregularity import Irregularity, IrregularitySum, sample_irregularity
from .line import LineResult, simulate_line, synthesize_line
from .modal import ModeCounts
from .noise import NoiseModel
from .profiles import CosineProfile, FreeProfile
from .record import Record, read_record, write_record
from .scan import ScanResult, scan
from .scenario import Scenario
from .settlement import (
    CosineSettlement,
    FreeFormSettlement,
    SettlementSum,
    UniformSettlement,
)
from .static import StaticResult, base_deflection_at, rail_deflection_at, solve_static
from .sweep import SweepResult, settlement_limits, sweep
from .track import Track
from .vehicle import VEHICLES, AbstractVehicle, Train, Vehicle, vehicle_preset
from .wheelrail import Hertz

# importing the modules above starts no computation; this must run before anything does
avoid_cpu_scheduler_deadlock()

__all__ = [
    "CosineProfile",
    "CosineSettlement",
    "Experiment",
    "FitResult",
    "FreeProfile",
    "Record",
    "fit",
    "read_record",
    "synthesize",
    "write_record",
    "LineResult",
    "ScanResult",
    "scan",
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
    "Track",
    "UniformSettlement",
    "AbstractVehicle",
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
