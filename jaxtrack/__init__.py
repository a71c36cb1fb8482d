"""jaxtrack: differentiable vehicle-slab track dynamics over settled subgrade."""

from .contact import ExactContact, SmoothContact
from .dynamics import DynamicResult, check_time_step, simulate
from .irregularity import Irregularity, sample_irregularity
from .modal import ModeCounts
from .settlement import (
    CosineSettlement,
    FreeFormSettlement,
    SettlementSum,
    UniformSettlement,
)
from .static import StaticResult, base_deflection_at, rail_deflection_at, solve_static
from .track import Track
from .vehicle import Vehicle
from .wheelrail import Hertz

__all__ = [
    "CosineSettlement",
    "DynamicResult",
    "Hertz",
    "Irregularity",
    "ModeCounts",
    "check_time_step",
    "sample_irregularity",
    "simulate",
    "ExactContact",
    "FreeFormSettlement",
    "SettlementSum",
    "SmoothContact",
    "StaticResult",
    "Track",
    "UniformSettlement",
    "Vehicle",
    "base_deflection_at",
    "rail_deflection_at",
    "solve_static",
]
